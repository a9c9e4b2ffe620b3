"""`--help` of every command of `aopi`, `rmp-can` and `virtual-rmp`: plain text (no reST
markup from the docstrings it is built from) and a help text for every option."""

import argparse
import re

import pytest

from aopi_hw.cli import build_parser as aopi_parser
from rmp_can.cli import build_parser as rmp_can_parser
from rmp_can.cli.framework import plain_text
from virtual_rmp.cli import build_parser as virtual_rmp_parser

MARKUP = re.compile(r"``|:[a-z]+(:[a-z]+)?:`|(?<![\w`])`[^`\n]+`(?![\w`])")


def _parsers(parser, name):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


ALL = [*_parsers(aopi_parser(), "aopi"), *_parsers(rmp_can_parser(), "rmp-can"),
       *_parsers(virtual_rmp_parser(), "virtual-rmp")]


@pytest.mark.parametrize("name, parser", ALL, ids=[n for n, _ in ALL])
def test_help_is_plain_text(name, parser):
    text = parser.format_help()
    bad = [line for line in text.splitlines() if MARKUP.search(line)]
    assert not bad, f"{name} --help shows markup: {bad}"


@pytest.mark.parametrize("name, parser", ALL, ids=[n for n, _ in ALL])
def test_every_option_has_help(name, parser):
    missing = [a.option_strings or a.dest for a in parser._actions
               if a.help is None and not isinstance(a, argparse._SubParsersAction)]
    assert not missing, f"{name}: options without help text: {missing}"


def test_plain_text_removes_roles_literals_and_double_colons():
    assert plain_text("see :func:`~aopi_hw.cli.experiment.run` and ``--jobs``") == "see run and --jobs"
    assert plain_text(":mod:`rmp_can.messages`, `x`, Examples::") == "rmp_can.messages, x, Examples:"
    assert plain_text(":ref:`the guide <guide>`") == "the guide"
    assert plain_text('``{"estop": true}``') == '{"estop": true}'
