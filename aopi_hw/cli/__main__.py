"""``python -m aopi_hw.cli``: the same as the ``aopi`` command."""

import sys

from aopi_hw.cli import main

sys.exit(main())
