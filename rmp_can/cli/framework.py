"""The small subcommand framework both CLIs (``rmp-can`` and ``aopi``) use.

A CLI is a table ``name -> module``; each module has ``add_parser(subparsers)`` (which sets
``func``) and is imported lazily, so a subcommand whose optional dependency is missing is
listed as unavailable instead of breaking the others. Errors of the given types become one
line on stderr and exit 1; Ctrl-C exits 130; a closed stdout pipe exits quietly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys
from collections.abc import Mapping, Sequence


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0 (NaN and inf would make a wait never
    end; they are refused with a clear message)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (v > 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number of seconds > 0")
    return v


# --- help text from docstrings ---------------------------------------------------------------
# Subcommand descriptions are their modules' docstrings, written in Sphinx/reST for the API
# docs. A terminal shows them plain: ``x`` -> x, :func:`~a.b.c` -> c, :ref:`text <t>` -> text,
# `x` -> x, "Examples::" -> "Examples:".
_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`<]*?)\s*(?:<([^`>]*)>)?`")
_LITERAL = re.compile(r"``(.+?)``")
_INTERPRETED = re.compile(r"(?<![`\w])`([^`\n]+)`(?![`\w])")


def _role(m: re.Match[str]) -> str:
    tilde, text, target = m.group(1), m.group(2).strip(), m.group(3)
    if target is not None and text:
        return text
    name = text or (target or "")
    return name.rsplit(".", 1)[-1] if tilde else name


def plain_text(text: str) -> str:
    """``text`` (a reST docstring) with its inline markup removed, for ``--help``."""
    text = _ROLE.sub(_role, text)
    text = _LITERAL.sub(r"\1", text)
    text = _INTERPRETED.sub(r"\1", text)
    return re.sub(r"(?<=\w)::$", ":", text, flags=re.MULTILINE)


def plain_help(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Remove reST markup from ``parser``'s description, epilog and every help text, and
    from all its subparsers' (recursively). Returns ``parser``."""
    for attr in ("description", "epilog"):
        value = getattr(parser, attr)
        if isinstance(value, str):
            setattr(parser, attr, plain_text(value))
    for action in parser._actions:
        if isinstance(action.help, str):
            action.help = plain_text(action.help)
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                if isinstance(choice.help, str):
                    choice.help = plain_text(choice.help)
            for sub in set(action.choices.values()):
                plain_help(sub)
    for group in parser._action_groups:
        if isinstance(group.description, str):
            group.description = plain_text(group.description)
    return parser


def build_parser(prog: str, description: str, subcommands: Mapping[str, str]
                 ) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in subcommands.items():
        try:
            importlib.import_module(module).add_parser(sub)
        except ImportError as exc:  # a subcommand whose optional dependency is missing
            p = sub.add_parser(name, help=f"(unavailable: {exc}; see the extras in the README)")
            p.set_defaults(_unavailable=str(exc))
    return plain_help(parser)


def missing_extra(exc: ImportError, extras: Mapping[str, str], dist: str) -> str | None:
    """The one-line advice for an optional dependency that is not installed: which extra of
    ``dist`` brings it (``extras``: top-level module -> extra name), or None."""
    name = (getattr(exc, "name", None) or "").split(".")[0]
    extra = extras.get(name)
    if extra is None:
        return None
    return (f"needs the optional '{extra}' dependencies (module {name} is not installed): "
            f"pip install '{dist}[{extra}]'")


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None,
            errors: tuple[type[BaseException], ...], *,
            extras: Mapping[str, str] | None = None, dist: str = "aopi-hw") -> int:
    args = parser.parse_args(argv)
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    where = f"{parser.prog} {args.command}"
    if getattr(args, "_unavailable", None):
        print(f"{where}: unavailable: {args._unavailable}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except ImportError as exc:
        advice = missing_extra(exc, extras or {}, dist)
        if advice is None:
            raise
        print(f"{where}: {advice}", file=sys.stderr)
        return 2
    except errors as exc:
        print(f"{where}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `... | head`: the reader left, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
