"""The one error type of the package, and the few cases callers tell apart.

Every problem with user data (files, segments, parameters, plans, protocol messages) is
raised as :class:`VCPPError` (or a subclass of it) with a message that says what was wrong
and what to do about it. The command line turns it into a one-line message and exit code 2.
Subclasses exist only where a caller acts on the kind of failure, never to be matched by text.
"""


class VCPPError(Exception):
    """Bad input or an impossible request; the message tells the user the fix."""


class PlanFileError(VCPPError):
    """A ``plan.json`` that is missing, damaged, of another format or version, or not executable."""


class JournalError(VCPPError):
    """An execution journal that is unreadable or belongs to another plan."""


class NothingLeftError(VCPPError):
    """The safety margin (or an empty segmentation) leaves no voxel to plan: re-planning reports
    this as the result "nothing left to plan", a first plan as an error."""


class OutputExistsError(VCPPError):
    """The output folder already holds an earlier output set: the caller may choose to replace it
    (the command line's ``--force``) or to name another folder."""


__all__ = ["VCPPError", "PlanFileError", "JournalError", "NothingLeftError", "OutputExistsError"]
