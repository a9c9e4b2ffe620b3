"""The reliability fault campaign (docs/reliability.md): a thin CLI over ``faultlab``.

    .venv/bin/python tools/fault_campaign.py                 # every scenario, Markdown table
    .venv/bin/python tools/fault_campaign.py --json          # the same as JSON
    .venv/bin/python tools/fault_campaign.py --transport lockstep --only silent_300ms
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

# faultlab is repo-local test infrastructure, not installed with the distribution: a script
# run from tools/ finds it at the repository root (as pytest does through its pythonpath).
_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from faultlab.cli import main as _main  # noqa: E402  (importable only after the line above)


def main(argv: Sequence[str] | None = None) -> int:
    return _main(argv)


if __name__ == "__main__":
    sys.exit(main())
