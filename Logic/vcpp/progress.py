"""Progress for long work, as a terminal user or a log reader wants it.

On a terminal: one bar redrawn in place. Elsewhere (a log, a pipe, CI): a plain line now and
then (every ``line_every_pct`` percent or ``line_every_s`` seconds), never a ``\\r`` per step.
Nothing is shown for work that ends within ``quiet_s`` seconds.
"""

from __future__ import annotations

import sys
import time
from typing import Optional, TextIO


def bar(fraction: float, width: int = 30) -> str:
    """``[#####-----]`` for a fraction in [0, 1]."""
    n = int(max(0.0, min(1.0, fraction)) * width)
    return "[" + "#" * n + "-" * (width - n) + "]"


class ProgressReporter:
    """Reports ``done`` of ``total`` steps with a text (see the module docstring)."""

    def __init__(self, stream: Optional[TextIO] = None, quiet_s: float = 2.0, line_every_pct: float = 5.0,
                 line_every_s: float = 10.0, enabled: bool = True):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.quiet_s, self.every_pct, self.every_s = quiet_s, line_every_pct, line_every_s
        self.enabled = enabled
        self.t0 = time.monotonic()
        self._last_t = -1e9
        self._last_pct = -1e9
        self._drawn = False

    def update(self, done: int, total: int, text: str = "", force: bool = False) -> None:
        """Report progress; shown according to the rules above (``force``: shown now, e.g. a phase change)."""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.t0 < self.quiet_s and not (force and self._drawn):
            return
        frac = done / total if total else 1.0
        if self.tty:
            self.stream.write(f"\r{bar(frac)} {done}/{total} {text}"[:160].ljust(100))
            self.stream.flush()
            self._drawn = True
            return
        pct = 100 * frac
        if force or pct - self._last_pct >= self.every_pct or now - self._last_t >= self.every_s or done == total:
            self.stream.write(f"{pct:5.1f} % ({done}/{total}) {text}\n")
            self.stream.flush()
            self._last_t, self._last_pct = now, pct
            self._drawn = True

    def close(self) -> None:
        """End the bar's line (terminal) so the next output starts on a new line."""
        if self.enabled and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
