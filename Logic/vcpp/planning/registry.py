"""The planners by name, looked up lazily.

Each entry names the module and the class of a planner; the module is imported only when
the planner is used, so code that only needs the names (the plan document, the command
line's choices, the Slicer module's menu) loads no planner, numba or scipy.

Adding a planner: write one module with a class that has ``name``, ``summary`` and
``plan_stops(workspace, candidates, params) -> Stops`` (see :mod:`.interface`), and add one
line to ``_REGISTRY`` below.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ..errors import VCPPError

if TYPE_CHECKING:  # pragma: no cover
    from .interface import Planner

#: name -> (module, class, one-line summary)
_REGISTRY: dict[str, tuple[str, str, str]] = {
    "vcpp": ("vcpp.planning.wavefront", "WavefrontPlanner",
             "VCPP: spherical shells around the start, least-cost greedy order in each (the paper)"),
    "layered": ("vcpp.planning.layered", "LayeredPlanner",
                "layer-by-layer baseline: layers across the axis, a clockwise spiral in each"),
    "aspiration": ("vcpp.planning.aspiration", "AspirationPlanner",
                   "a path grown for the suction radius: each move the one that sweeps the most, relocating in VCPP's shells"),
}


def planner_names() -> tuple[str, ...]:
    """The registered planner names, in registration order."""
    return tuple(_REGISTRY)


def planner_summary(name: str) -> str:
    """One line saying what the named planner does."""
    return _entry(name)[2]


def get_planner(name: str) -> "Planner":
    """An instance of the named planner (imports its module on first use)."""
    module, cls, _ = _entry(name)
    return getattr(importlib.import_module(module), cls)()


def check_planner_name(name: str) -> str:
    """``name`` if it is a registered planner, else a :class:`VCPPError` listing the choices."""
    _entry(name)
    return name


def _entry(name: str) -> tuple[str, str, str]:
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise VCPPError(f"unknown planner {name!r}: choose one of {', '.join(_REGISTRY)}") from None
