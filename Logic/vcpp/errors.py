"""The one error type of the package, and the few cases callers tell apart.

Every problem with user data (files, segments, parameters, plans, protocol messages) is
raised as :class:`VCPPError` (or a subclass of it) with a message that says what was wrong
and what to do about it. The command line turns it into a one-line message and exit code 2.
Subclasses exist only where a caller acts on the kind of failure, never to be matched by text.
"""

from __future__ import annotations

import re

#: How a message names a user's parameter (written ``«name»`` in it, the request's field name) when
#: the library or the Slicer module shows it; the command line shows its option instead (``--name``).
PARAMETER_WORDS = {
    "q": "the robot configuration", "shift": "the brain-shift share", "voxel_size": "the voxel size",
    "segment": "the segment", "label": "the label value", "component": "the piece", "rounds": "the number of rounds",
    "stop_ml": "the stop volume", "radius": "the tube radius", "tube": "the tube", "weights": "the cost weights",
    "shells": "the number of shells", "jump_mm": "the jump limit", "margin_mm": "the safety margin",
    "aspiration_radius_mm": "the aspiration radius", "clearance_mm": "the clearance", "standoff": "the standoff",
    "dwell_s": "the dwell", "margin_method": "the margin method", "body": "the body volume", "journal": "the journal",
    "out": "the output folder", "entries": "the number of entry paths", "radii": "the tubes", "planners": "the planners",
    "scheduler": "the scheduler", "cone_deg": "the cone", "candidates": "the number of candidates",
    "target": "the target", "tubes": "the tubes", "port": "the port", "tube_at": "the waypoint to draw the tube at",
    "resume": "resuming", "protocol": "the protocol", "margins": "the margins",
}
_NAMED = re.compile(r"«(\w+)»")


class VCPPError(Exception):
    """Bad input or an impossible request; the message tells the user the fix.

    A message names a user's parameter as ``«name»`` (the request's field): ``str()`` shows it in words
    for library and Slicer users (:data:`PARAMETER_WORDS`), the command line as its option
    (:meth:`text` with its own names), so the library never speaks of command-line flags."""

    def __str__(self) -> str:
        return self.text(lambda name: PARAMETER_WORDS.get(name, name.replace("_", " ")))

    def text(self, name_of) -> str:
        """The message with each parameter named by ``name_of(field name)``."""
        return _NAMED.sub(lambda m: name_of(m.group(1)), super().__str__())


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
