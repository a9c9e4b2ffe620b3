"""The reliability fault campaign (docs/reliability.md): a thin CLI over ``faultlab``.

    .venv/bin/python -m tools.fault_campaign                 # every scenario, Markdown table
    .venv/bin/python -m tools.fault_campaign --json          # the same as JSON
    .venv/bin/python -m tools.fault_campaign --transport lockstep --only silent_300ms
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

# faultlab is repo-local test infrastructure, not installed with the distribution: run as
# python -m tools.fault_campaign from the repository root, which is then on sys.path
from tests.faultlab.cli import main as _main


def main(argv: Sequence[str] | None = None) -> int:
    return _main(argv)


if __name__ == "__main__":
    sys.exit(main())
