"""Every command the README shows is a command our CLIs accept (issue 27): each `aopi`,
`rmp-can` and `virtual-rmp` line in its code blocks parses with that program's own parser,
options and values included. (The day's commands also run, on the emulated robot, in
tools/measure_docs.py, which regenerates the README's figure and timings.)"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from aopi_hw.cli import build_parser as aopi_parser
from rmp_can.cli import build_parser as rmp_can_parser
from rmp_can.cli.framework import join_negative_values
from virtual_rmp.cli import build_parser as virtual_rmp_parser

README = Path(__file__).resolve().parents[2] / "README.md"
PARSERS = {"aopi": aopi_parser, "rmp-can": rmp_can_parser, "virtual-rmp": virtual_rmp_parser}


def _commands() -> list[str]:
    blocks = re.findall(r"```\n(.*?)```", README.read_text(), flags=re.S)
    out = []
    for block in blocks:
        for line in block.splitlines():
            line = line.split("  #", 1)[0].split(" # ", 1)[0].strip()
            if line.split(" ", 1)[0] in PARSERS:
                out.append(line)
    return out


COMMANDS = _commands()


def test_the_readme_shows_commands() -> None:
    assert len(COMMANDS) >= 15
    assert {c.split(" ", 1)[0] for c in COMMANDS} == set(PARSERS)


@pytest.mark.parametrize("line", COMMANDS)
def test_each_readme_command_parses(line: str) -> None:
    prog, *argv = shlex.split(line)
    parser = PARSERS[prog]()
    try:
        parser.parse_args(join_negative_values(parser, argv))
    except SystemExit as exc:  # argparse's way of refusing
        pytest.fail(f"the README's `{line}` is refused by {prog} (exit {exc.code})")
