"""Optional compilation with numba, for the sequential inner loops.

``njit`` is numba's decorator when numba is installed and the identity otherwise,
so the same source runs compiled or in plain Python (much slower, same results).
Only the modules with compiled loops (:mod:`vcpp.robot.checks`,
:mod:`vcpp.planning.tour`) import this: reading or executing a plan never loads numba.
"""

from __future__ import annotations

try:  # numba is optional: without it the same loops run in plain Python
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False

    def njit(*args, **kwargs):
        def wrap(f):
            return f

        return wrap if not (args and callable(args[0])) else args[0]

__all__ = ["HAVE_NUMBA", "njit"]
