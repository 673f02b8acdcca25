"""The ``vcpp`` command line: argument parsing and printing only; the work is done by the
library (:mod:`vcpp.workflows`, :mod:`vcpp.planning.pipeline`, :mod:`vcpp.postop`, ...).

One module per command group (:mod:`.planning`, :mod:`.postop`, :mod:`.batch`, :mod:`.robot`),
each registering its commands; the option groups they share and the one request builder in
:mod:`.options`. Every user error ends with one line ``vcpp: error: ...`` and exit code 2; no
traceback, and no partial output (all writers are atomic, output sets are swapped in whole).
"""

from __future__ import annotations

import argparse
import signal
import sys

from .. import __version__
from ..errors import OutputExistsError, VCPPError
from . import batch, planning, postop, robot
from .options import EXIT_CODES, HelpFormatter

#: The command groups, in the order ``vcpp --help`` lists their commands.
GROUPS = (planning, postop, batch, robot)
#: Request fields whose option is not their name with dashes (the library's messages name fields).
_OPTION_OF = {"margin_mm": "--margin", "aspiration_radius_mm": "--aspiration-radius", "clearance_mm": "--clearance",
              "jump_mm": "--jump", "dwell_s": "--dwell", "cone_deg": "--cone"}


def option_of(field_name: str) -> str:
    """The command-line option of a request field a library message names."""
    return _OPTION_OF.get(field_name, "--" + field_name.replace("_", "-"))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vcpp", description="3-D volume coverage path planning for robotic ICH evacuation",
                                 epilog=EXIT_CODES, formatter_class=HelpFormatter)
    ap.add_argument("--version", action="version", version=f"vcpp {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    def command(name: str, help: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=help, epilog=EXIT_CODES, formatter_class=HelpFormatter)

    for group in GROUPS:
        group.register(command)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code (see ``vcpp --help``)."""
    interrupted = []
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum, frame):
        # remember Ctrl-C: one arriving inside an import surfaces as an ImportError, not a KeyboardInterrupt
        interrupted.append(signum)
        raise KeyboardInterrupt

    if previous is signal.default_int_handler:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        # building the parser is inside: a Ctrl-C there (a tenth of a second in) is an interruption too
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("vcpp: interrupted", file=sys.stderr)
        return 130
    except OutputExistsError as exc:
        print(f"vcpp: error: {exc.text(option_of)} (--force replaces it)", file=sys.stderr)
        return 2
    except VCPPError as exc:
        print(f"vcpp: error: {exc.text(option_of)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system said no (no permission, disk full)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"vcpp: error: {exc.strerror or exc}{where}: check the paths and permissions", file=sys.stderr)
        return 2
    except Exception:
        if interrupted:
            print("vcpp: interrupted", file=sys.stderr)
            return 130
        raise
    finally:
        # the command's work is done (or refused): as a program, a late Ctrl-C changes nothing now;
        # called as a function, the caller's handler is back
        signal.signal(signal.SIGINT, signal.SIG_IGN if argv is None else previous)


__all__ = ["build_parser", "main"]
