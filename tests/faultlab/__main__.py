import sys

from tests.faultlab.cli import main

sys.exit(main())
