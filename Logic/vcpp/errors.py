"""The one error type of the package.

Every problem with user data (files, segments, parameters, plans, protocol
messages) is raised as :class:`VCPPError` with a message that says what was
wrong and what to do about it. The command line turns it into a one-line
message and exit code 2.
"""


class VCPPError(Exception):
    """Bad input or an impossible request; the message tells the user the fix."""
