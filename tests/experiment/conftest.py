"""The tiny experiment, run once per test session and shared by every check against it
(tests/experiment/*): ``aopi experiment`` in this process (``--jobs 1``) on the smallest
protocol that still exercises everything -- two seeds, every strategy, a hybrid fork, two
checkpoints after the baseline's, held-out test and validation goals.

Its tests carry ``xdist_group("tiny_experiment")`` so that under ``pytest -n 2`` (make test
runs ``--dist loadgroup``) they share one worker and the run happens once.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from aopi_hw.cli import build_parser, main
from aopi_hw.cli.experiment import config_for
from aopi_hw.experiment.protocol import ProtocolConfig

TINY_ARGS = ["--seeds", "1,2", "--budget", "2", "--test-goals", "1", "--validation-goals", "1",
             "--demos", "3", "--eval-every", "1", "--hybrid-demos", "1", "--no-progress"]
TINY_SEEDS = (1, 2)
DATASETS = ("baseline", "advised", "hybrid", "teleoperation")


def tiny_config() -> ProtocolConfig:
    """The ProtocolConfig the CLI builds from TINY_ARGS."""
    return config_for(build_parser().parse_args(["experiment", *TINY_ARGS]))


@pytest.fixture(scope="session")
def tiny_experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The output directory of the tiny run (results.json, run.json, report.md, the figures,
    seedN/<strategy>.db). Read it; never write into it."""
    out = tmp_path_factory.mktemp("tiny_experiment") / "out"
    assert main(["experiment", *TINY_ARGS, "--jobs", "1", "--out", str(out)]) == 0
    return out
