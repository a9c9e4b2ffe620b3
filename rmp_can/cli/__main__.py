"""``python -m rmp_can.cli``: the same as the ``rmp-can`` command."""

import sys

from rmp_can.cli import main

sys.exit(main())
