"""``python -m vcpp`` is the ``vcpp`` command."""

import sys

try:
    from .cli import main
except KeyboardInterrupt:  # Ctrl-C while the command line itself is still being imported
    print("vcpp: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
