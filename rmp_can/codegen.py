"""Generate the codec's straight-line code from the layout table
(:data:`rmp_can.messages.LAYOUTS`): ``rmp_can/_codec_gen.py``, checked in.

For every message a decoder ``_d<id>(data, profile, strict)``, a fast packer
``_p<id>(profile, *fields)`` (one unchecked ``struct`` call; on failure the checked path of
:mod:`rmp_can.wirecheck`, which raises the precise error) and an encoder ``_e<id>(msg,
profile)``; and, for the two status-cycle orders (CAN, with 0x688; USB, without), a factory
``make_cycle_packer_<n>(profile)`` of a function packing a whole cycle in one call (one
``struct`` pack per message) with the profile's constants bound. Straight-line code with no
per-field dispatch at run time, the way :mod:`dataclasses` writes ``__init__``, but
generated here once and checked in (no ``exec`` at import). A test proves regenerating
changes nothing, as for the DBC.

    python -m rmp_can.codegen            # rewrite rmp_can/_codec_gen.py
    python -m rmp_can.codegen --check    # exit 1 if it is not what the table gives
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from rmp_can import ids
from rmp_can.messages import LAYOUT_BY_ID, LAYOUTS, Command, Layout

DEFAULT_PATH = Path(__file__).with_name("_codec_gen.py")
#: The status-cycle orders that get a generated one-struct packer: CAN (with the 0x688 UI
#: heartbeat) and the RMP's USB (without).
CYCLE_ORDERS: tuple[tuple[int, ...], ...] = (
    ids.STATUS_CYCLE_ORDER,
    tuple(i for i in ids.STATUS_CYCLE_ORDER if i != ids.UI_HEARTBEAT),
)


def _decode_exprs(lay: Layout) -> tuple[list[str], list[str], list[str]]:
    """(slot variable names, checks to run, one expression per field) of a decoder."""
    slots: list[str] = []
    checks: list[str] = []
    exprs: list[str] = []
    for j, f in enumerate(lay.fields):
        base = len(slots)
        names = [f"s{base + i}" for i in range(f.slots)]
        slots += names
        s0 = names[0]
        if f.kind == "words":
            exprs.append("(" + ", ".join(names) + ",)")
        elif f.kind == "enum":
            checks.append(
                f"try:\n        v{j} = _V{lay.can_id}_{j}[{s0}]\n    except KeyError:\n"
                f"        raise CodecError(f\"0x{lay.can_id:03X}: unknown {f.what} {{{s0}}}\") "
                f"from None")
            exprs.append(f"v{j}")
        elif f.kind == "i32":
            exprs.append(f"(({names[1]} << 16) | {s0}) / p.{f.scale}")
        elif f.scale is not None:
            exprs.append(f"{'-' if f.sign < 0 else ''}{s0} / p.{f.scale}")
        elif f.per_count is not None:
            exprs.append(f"p.{f.offset} + p.{f.per_count} * {s0}" if f.offset
                         else f"{s0} * p.{f.per_count}")
        else:
            exprs.append(s0)
    return slots, checks, exprs


def _encode_exprs(lay: Layout, args: Sequence[str | list[str]],
                  kp: Callable[[str, bool], str]) -> tuple[list[str], list[str]]:
    """(statements, slot expressions) packing ``args`` (one per field) for ``lay``. A words
    field's argument is a tuple variable, or a list of one variable per word;
    ``kp(attr, inverse)`` is how a profile constant (or its inverse) is written."""
    stmts: list[str] = []
    out: list[str] = []
    for j, (f, a) in enumerate(zip(lay.fields, args, strict=True)):
        if f.kind == "words":
            if isinstance(a, list):
                out += a
            else:
                ws = [f"{a}_{i}" for i in range(f.n)]
                stmts.append(", ".join(ws) + f", = {a}")
                out += ws
            continue
        assert isinstance(a, str)
        if f.kind == "enum":
            out.append(f"_E{lay.can_id}_{j}[{a}]")
        elif f.kind == "i32":
            c = f"{a}_c"
            stmts.append(f"{c} = _round({a} * {kp(f.scale, False)})")   # type: ignore[arg-type]
            # the signed high word's struct range check is exactly the int32 range check
            out += [f"{c} & 0xFFFF", f"{c} >> 16"]
        elif f.scale is not None:
            out.append(f"_round({'-' if f.sign < 0 else ''}{a} * {kp(f.scale, False)})")
        elif f.per_count is not None:
            inv = kp(f.per_count, True)
            out.append(f"_round(({a} - {kp(f.offset, False)}) * {inv})" if f.offset
                       else f"_round({a} * {inv})")
        else:
            out.append(a)
    return stmts, out


def _layout_source(lay: Layout) -> str:
    """Decoder ``_d<id>(data, p, strict)``, packer ``_p<id>(p, *fields)`` and encoder
    ``_e<id>(msg, p)`` of one message."""
    i = lay.can_id
    names = [f.name for f in lay.fields]
    slots, checks, exprs = _decode_exprs(lay)
    post = "    if strict:\n        check_command(m, p)\n" if lay.cls is Command else ""
    body = "".join(f"    {c}\n" for c in checks)
    # The message is built with its slots' descriptors, not the frozen dataclass __init__
    # (one object.__setattr__ per field): the same object, ~40 % cheaper (the driver
    # decodes ~600 frames per simulated second).
    sets = "".join(f"    _F{i}_{j}(m, {e})\n" for j, e in enumerate(exprs))
    dec = (f"def _d{i}(data, p, strict):\n"
           f"    {', '.join(slots)} = _S{i}.unpack(data)\n{body}"
           f"    m = _new({lay.cls.__name__})\n{sets}{post}    return m\n")
    stmts, out = _encode_exprs(
        lay, names, lambda attr, inv: f"(1.0 / p.{attr})" if inv else f"p.{attr}")
    inner = "".join(f"        {s}\n" for s in stmts)
    pack = (f"def _p{i}(p, {', '.join(names)}):\n    try:\n{inner}"
            f"        return _S{i}.pack({', '.join(out)})\n"
            f"    except _PACK_ERRORS:\n"
            f"        return _checked_pack(_L{i}, p, ({', '.join(names)},))\n")
    check = "    check_command(m, p)\n" if lay.cls is Command else ""
    enc = (f"def _e{i}(m, p):\n{check}"
           f"    return _p{i}(p, {', '.join('m.' + n for n in names)})\n")
    return dec + "\n" + pack + "\n" + enc


def _cycle_source(n: int, order: Sequence[int]) -> str:
    """``make_cycle_packer_<n>(p)``: a function of every message's fields in ``order`` (each
    words tuple as separate words) returning ``[(can_id, payload), ...]``."""
    lays = [LAYOUT_BY_ID[i] for i in order]
    consts: dict[str, str] = {}

    def kp(attr: str, inverse: bool) -> str:
        name = f"{'kinv' if inverse else 'k'}_{attr}"
        consts[name] = f"1.0 / p.{attr}" if inverse else f"p.{attr}"
        return name

    args: list[str] = []
    stmts: list[str] = []
    packs: list[str] = []          # one struct pack per message (fewer allocations than one
    calls: list[str] = []          # 80-byte pack cut into slices); the checked fallback's calls
    for m, lay in enumerate(lays):
        fargs: list[str | list[str]] = []
        call_args = []
        for j, f in enumerate(lay.fields):
            if f.kind == "words":
                ws = [f"m{m}_{j}_{w}" for w in range(f.n)]
                args += ws
                fargs.append(ws)
                call_args.append("(" + ", ".join(ws) + ",)")
            else:
                args.append(f"m{m}_{j}")
                fargs.append(f"m{m}_{j}")
                call_args.append(f"m{m}_{j}")
        st, out = _encode_exprs(lay, fargs, kp)
        stmts += st
        packs.append(f"(0x{lay.can_id:03X}, pack{lay.can_id}({', '.join(out)}))")
        calls.append(f"(0x{lay.can_id:03X}, _p{lay.can_id}(p, {', '.join(call_args)}))")
    inner = "".join(f"            {s}\n" for s in stmts)
    bound = "".join(f"    {k} = {v}\n" for k, v in consts.items())
    bound += "".join(f"    pack{lay.can_id} = _S{lay.can_id}.pack\n" for lay in lays)
    return (f"def make_cycle_packer_{n}(p):\n{bound}\n"
            f"    def pack_cycle({', '.join(args)}):\n        try:\n{inner}"
            f"            return [{', '.join(packs)}]\n"
            f"        except _PACK_ERRORS:\n            return [{', '.join(calls)}]\n"
            f"    return pack_cycle\n")


def render() -> str:
    """The text of ``rmp_can/_codec_gen.py``."""
    for lay in LAYOUTS:
        # decoders build messages without __init__: nothing may hide in a __post_init__
        if hasattr(lay.cls, "__post_init__"):
            raise ValueError(f"{lay.cls.__name__} has a __post_init__ the decoders would skip")
    classes = sorted({lay.cls.__name__ for lay in LAYOUTS})
    out = ['"""Generated by ``python -m rmp_can.codegen`` from the layout table',
           "(rmp_can.messages.LAYOUTS): do not edit; change the table and regenerate",
           '(tests/rmp_can/test_layout.py fails while this file is stale)."""',
           "# ruff: noqa",
           "# mypy: ignore-errors",
           "# fmt: off",
           "import struct",
           "",
           "from rmp_can.errors import CodecError",
           "from rmp_can.messages import LAYOUT_BY_ID, " + ", ".join(classes),
           "from rmp_can.wirecheck import PACK_ERRORS as _PACK_ERRORS",
           "from rmp_can.wirecheck import check_command",
           "from rmp_can.wirecheck import checked_pack as _checked_pack",
           "",
           "# messages are built through their slots' descriptors, not the frozen dataclass",
           "# __init__ (one object.__setattr__ per field): the same object, ~40 % cheaper",
           "_new = object.__new__",
           "# round() of a float without round()'s method lookup (2.4x fewer instructions);",
           "# anything not a float raises TypeError and takes the checked path",
           "_round = float.__round__",
           ""]
    for lay in LAYOUTS:
        i = lay.can_id
        out += ["", f"# --- 0x{i:03X} {lay.name}", "",
                f"_S{i} = struct.Struct({lay.struct_format!r})",
                f"_L{i} = LAYOUT_BY_ID[0x{i:03X}]"]
        for j, f in enumerate(lay.fields):
            out.append(f"_F{i}_{j} = {lay.cls.__name__}.__dict__[{f.name!r}].__set__")
            if f.kind == "enum":
                assert f.values is not None
                out.append(f"_V{i}_{j} = {dict(f.values)!r}")
                out.append(f"_E{i}_{j} = {dict((v, k) for k, v in f.values.items())!r}")
        out += ["", "", _layout_source(lay).rstrip()]
    out += ["", "", "DECODERS = {" + ", ".join(f"0x{lay.can_id:03X}: _d{lay.can_id}"
                                            for lay in LAYOUTS) + "}",
            "PACKERS = {" + ", ".join(f"0x{lay.can_id:03X}: _p{lay.can_id}" for lay in LAYOUTS)
            + "}",
            "ENCODERS = {" + ", ".join(f"{lay.cls.__name__}: _e{lay.can_id}" for lay in LAYOUTS)
            + "}", ""]
    for n, order in enumerate(CYCLE_ORDERS):
        out += ["", _cycle_source(n, order).rstrip()]
    out += ["", "", "CYCLE_PACKER_FACTORIES = {"]
    for n, order in enumerate(CYCLE_ORDERS):
        out.append(f"    ({', '.join(f'0x{i:03X}' for i in order)}): make_cycle_packer_{n},")
    out.append("}")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rmp_can.codegen",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DEFAULT_PATH), help="where to write the module")
    ap.add_argument("--check", action="store_true",
                    help="do not write: exit 1 if the file differs from what the table gives")
    args = ap.parse_args(argv)
    text = render()
    return write_or_check(Path(args.out), text, args.check, "codegen", "rmp_can.codegen")


def write_or_check(path: Path, text: str, check: bool, tool: str, module: str) -> int:
    """A generated file's last step (``python -m rmp_can.codegen`` and ``rmp_can.dbcgen``):
    write ``text`` to ``path``, or with ``check`` compare and exit 1 if it is stale."""
    if check:
        try:
            same = path.read_text(encoding="utf-8") == text
        except OSError as exc:
            print(f"{tool}: cannot read {path}: {exc.strerror}", file=sys.stderr)
            return 1
        if not same:
            print(f"{tool}: {path} is not what rmp_can.messages.LAYOUTS gives; run "
                  f"python -m {module}", file=sys.stderr)
            return 1
        return 0
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
