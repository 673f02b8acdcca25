"""``python -m vcpp`` is the ``vcpp`` command."""

import sys

from .cli import main

sys.exit(main())
