"""The small subcommand framework the CLIs (``rmp-can``, ``aopi``, ``virtual-rmp``) use.

A CLI is a table ``name -> module``; each module has ``add_parser(subparsers)`` (which sets
``func``) and is imported lazily, so a subcommand whose optional dependency is missing is
listed as unavailable instead of breaking the others.

One top-level handler per CLI (:func:`guard`): every error is one line on stderr and a
non-zero exit (1; argparse's usage errors 2; Ctrl-C 130), an error we did not foresee
included; the full traceback only with ``--debug`` (or ``-v``). Logged exceptions and
exceptions in threads are shortened to one line the same way. A closed stdout pipe
(``... | head``) exits quietly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys
import threading
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import NoReturn

#: An exception -> the one-line message for it (None: not one this CLI knows).
Translator = Callable[[BaseException], "str | None"]


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(text: object) -> str:
    """``text`` with its line breaks folded into "; " (one line for the terminal)."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def add_debug_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--debug", action="store_true",
                        help="print the full traceback of an error")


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
    parser = Parser(prog=prog, description=description)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v info, -vv debug); also full tracebacks")
    add_debug_argument(parser)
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


# ----------------------------------------------------------------------------- argv
#: A value that starts with a minus sign but is a number or a list of them ("-1,0,0",
#: "-1e-3", "-.5", "-inf"): argparse would take it for an option.
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def _one_value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Long options (of the parser and all its subparsers) that take exactly one value."""
    out: set[str] = set()
    for action in parser._actions:  # argparse has no public walk of its actions
        if isinstance(action, argparse._SubParsersAction):
            for sp in action.choices.values():
                out |= _one_value_options(sp)
        elif action.nargs is None and action.option_strings and not isinstance(
                action, (argparse._StoreConstAction, argparse._CountAction,
                         argparse._HelpAction, argparse._VersionAction)):
            out |= {o for o in action.option_strings if o.startswith("--")}
    return out


def join_negative_values(parser: argparse.ArgumentParser, argv: Iterable[str]) -> list[str]:
    """``--goal -1,0,0`` -> ``--goal=-1,0,0`` for options taking one value, so that values
    starting with a minus sign work without the ``=`` form."""
    opts = _one_value_options(parser)
    args = list(argv)
    out: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--":
            out += args[i:]
            break
        if a in opts and i + 1 < len(args) and _NEGATIVE_VALUE.match(args[i + 1]):
            out.append(f"{a}={args[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


# ----------------------------------------------------------------------------- handling
class _OneLineFormatter(logging.Formatter):
    """Log lines with an exception's type and message instead of its traceback."""

    def format(self, record: logging.LogRecord) -> str:
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            record = logging.makeLogRecord(record.__dict__)
            record.msg = f"{record.getMessage()} ({type(exc).__name__}: {one_line(exc)})"
            record.args = None
            record.exc_info, record.exc_text, record.stack_info = None, None, None
        return one_line(super().format(record))


def configure_logging(level: int | str, debug: bool,
                      fmt: str = "%(levelname)s %(name)s: %(message)s") -> None:
    """Logging to stderr; tracebacks in log records only when ``debug``."""
    root = logging.getLogger()
    for h in [h for h in root.handlers if getattr(h, "_aopi_cli", False)]:
        root.removeHandler(h)  # ours, from an earlier main() in this process
    if root.handlers:
        return  # configured by someone else (an embedding program, a test harness)
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter(fmt) if debug else _OneLineFormatter(fmt))
    handler._aopi_cli = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)


def _install_thread_hook(where: str, debug: bool) -> Callable[[], None]:
    old = threading.excepthook

    def hook(args: threading.ExceptHookArgs) -> None:
        if debug or args.exc_value is None:
            old(args)
            return
        name = args.thread.name if args.thread is not None else "?"
        print(f"{where}: error in thread {name}: {type(args.exc_value).__name__}: "
              f"{one_line(args.exc_value)}", file=sys.stderr)
    threading.excepthook = hook

    def restore() -> None:
        threading.excepthook = old
    return restore


def guard(where: str, fn: Callable[[], int | None], errors: tuple[type[BaseException], ...],
          *, debug: bool = False, translate: Translator | None = None,
          extras: Mapping[str, str] | None = None, dist: str = "aopi-hw") -> int:
    """Run ``fn`` as a CLI's body: its return value is the exit code; ``errors`` (ours)
    become ``where: error: MESSAGE`` (exit 1), anything else the same with the exception's
    type (exit 1); a missing optional dependency listed in ``extras`` says which extra of
    ``dist`` to install (exit 2); ``debug`` adds the traceback. Ctrl-C exits 130."""
    restore = _install_thread_hook(where, debug)
    try:
        return int(fn() or 0)
    except ImportError as exc:
        advice = missing_extra(exc, extras or {}, dist)
        if advice is None:
            return _report(where, exc, errors, debug, translate)
        if debug:
            traceback.print_exc()
        print(f"{where}: {advice}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{where}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `... | head`: the reader left, not an error
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except SystemExit:
        raise
    except Exception as exc:
        return _report(where, exc, errors, debug, translate)
    finally:
        restore()


def _report(where: str, exc: Exception, errors: tuple[type[BaseException], ...], debug: bool,
            translate: Translator | None) -> int:
    """Print ``exc`` as one line (with the traceback first when ``debug``); exit code 1."""
    known = isinstance(exc, errors)
    msg = None if known or translate is None else translate(exc)
    if msg is None and not known and isinstance(exc, OSError) and exc.strerror:
        msg = f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    if msg is None and not known and type(exc).__module__.split(".")[0] == "can":
        msg = f"python-can: {exc}"  # can.CanError and its kin: the message is for users
    if msg is None:
        msg = str(exc) if known else f"{type(exc).__name__}: {exc}"
        if not known and not debug:
            msg += " (an unexpected error; --debug shows where)"
    if debug:
        traceback.print_exception(exc)
    print(f"{where}: error: {one_line(msg) or type(exc).__name__}", file=sys.stderr)
    return 1


def _pop_debug(argv: list[str]) -> tuple[list[str], bool]:
    """``--debug`` anywhere on the line (``aopi run ... --debug`` as well as ``aopi --debug
    run ...``): taken out before parsing."""
    if "--" in argv:
        cut = argv.index("--")
        head, tail = argv[:cut], argv[cut:]
    else:
        head, tail = argv, []
    found = "--debug" in head
    return [a for a in head if a != "--debug"] + tail, found


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None,
            errors: tuple[type[BaseException], ...], translate: Translator | None = None, *,
            extras: Mapping[str, str] | None = None, dist: str = "aopi-hw") -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the chosen subcommand under
    :func:`guard`."""
    argv = sys.argv[1:] if argv is None else list(argv)
    argv, late_debug = _pop_debug(argv)
    args = parser.parse_args(join_negative_values(parser, argv))
    debug = bool(getattr(args, "debug", False) or late_debug or args.verbose > 0)
    configure_logging((logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)], debug)
    where = f"{parser.prog} {args.command}"
    if getattr(args, "_unavailable", None):
        print(f"{where}: unavailable: {args._unavailable}", file=sys.stderr)
        return 2
    return guard(where, lambda: args.func(args), errors, debug=debug, translate=translate,
                 extras=extras, dist=dist)
