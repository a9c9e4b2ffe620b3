"""Generate the DBC file from the layout table (:data:`rmp_can.messages.LAYOUTS`).

The checked-in ``rmp_can/rmp200.dbc`` (for cantools, SavvyCAN, ...) is this module's output
for the RMP 200 profile (the RMP 400 has the same constants); a test proves regenerating it
changes nothing, and another that cantools decodes every frame as ``rmp_can.codec`` does.

    python -m rmp_can.dbcgen            # rewrite rmp_can/rmp200.dbc
    python -m rmp_can.dbcgen --check    # exit 1 if the file is not what the table gives
    python -m rmp_can.dbcgen --model rmp100 --out rmp100.dbc
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rmp_can.codegen import write_or_check
from rmp_can.messages import LAYOUTS, Field, Layout
from rmp_can.units import ModelProfile, get_profile

DEFAULT_PATH = Path(__file__).with_name("rmp200.dbc")
_RANGES = {"s16": (-0x8000, 0x7FFF), "u16": (0, 0xFFFF), "enum": (0, 0xFFFF),
           "words": (0, 0xFFFF)}


def _num(x: float) -> str:
    """Shortest exact text of a number (integral values without a decimal point)."""
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def _signal(name: str, slot: int, signed: bool, factor: float, offset: float, lo: float,
            hi: float, unit: str, receiver: str) -> str:
    a, b = offset + factor * lo, offset + factor * hi
    return (f" SG_ {name} : {16 * slot + 7}|16@0{'-' if signed else '+'} "
            f"({_num(factor)},{_num(offset)}) [{_num(min(a, b))}|{_num(max(a, b))}] "
            f"\"{unit}\" {receiver}")


def _field_signals(f: Field, slot: int, p: ModelProfile, receiver: str) -> list[str]:
    unit = f.unit or f.dbc_unit
    if f.kind == "words":
        return [_signal(n, slot + i, False, 1, 0, 0, 0xFFFF, unit, receiver)
                for i, n in enumerate(f.dbc)]
    if f.kind == "i32":   # DBC has no word-swapped integers: value = Lo + Hi
        k = getattr(p, f.scale)  # type: ignore[arg-type]
        return [_signal(f.dbc[0] + "Lo", slot, False, 1 / k, 0, 0, 0xFFFF, unit, receiver),
                _signal(f.dbc[0] + "Hi", slot + 1, True, 65536 / k, 0, -0x8000, 0x7FFF, unit,
                        receiver)]
    lo, hi = _RANGES[f.kind]
    factor, offset = 1.0, 0.0
    if f.scale is not None:
        factor = f.sign / getattr(p, f.scale)
    elif f.per_count is not None:
        factor = getattr(p, f.per_count)
        offset = getattr(p, f.offset) if f.offset else 0.0
    elif f.dbc_scale is not None:
        factor = 1 / getattr(p, f.dbc_scale)
    if f.dbc_limit is not None:
        lim = getattr(p, f.dbc_limit)
        lo, hi = -lim, lim
    if f.values is not None:
        lo, hi = 0, max(f.values)
    if f.dbc_max is not None:
        hi = f.dbc_max
    return [_signal(f.dbc[0], slot, f.kind == "s16", factor, offset, lo, hi, unit, receiver)]


def _message(lay: Layout, p: ModelProfile) -> list[str]:
    receiver = "HOST" if lay.sender == "RMP" else "RMP"
    lines = [f"BO_ {lay.can_id} {lay.dbc_name}: 8 {lay.sender}"]
    slot = 0
    for f in lay.fields:
        lines += _field_signals(f, slot, p, receiver)
        slot += f.slots
    return lines


def render(profile: ModelProfile | str = "rmp200") -> str:
    """The DBC text for ``profile``'s scale factors."""
    p = get_profile(profile)
    models = "RMP 200/400" if p.name in ("rmp200", "rmp400") else "RMP 50/100"
    out = [f'VERSION "aopi-hw {models} 1.0"', "", "",
           "NS_ :", "\tCM_", "\tBA_DEF_", "\tBA_", "\tVAL_", "\tBA_DEF_DEF_", "",
           "BS_:", "", "BU_: RMP HOST", "", ""]
    for lay in LAYOUTS:
        out += _message(lay, p) + [""]
    out.append("")
    out.append(f'CM_ "Segway {models} (first generation) CAN protocol, as described in '
               "docs/protocol.md. Generated from rmp_can.messages.LAYOUTS by python -m "
               "rmp_can.dbcgen (do not edit by hand); tests/rmp_can/test_dbc.py proves it "
               'agrees with rmp_can.codec. SI units, REP 103 frames, CCW-positive.";')
    for lay in LAYOUTS:
        if lay.comment:
            out.append(f'CM_ BO_ {lay.can_id} "{lay.comment}";')
    for lay in LAYOUTS:
        for f in lay.fields:
            if f.comment:
                out.append(f'CM_ SG_ {lay.can_id} {f.dbc[0]} "{f.comment}";')
    for lay in LAYOUTS:
        for f in lay.fields:
            names = f.values or f.dbc_values
            if names:
                vals = " ".join(f'{k} "{v}"' for k, v in names.items())
                out.append(f"VAL_ {lay.can_id} {f.dbc[0]} {vals} ;")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rmp_can.dbcgen",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="rmp200", help="model profile (default rmp200)")
    ap.add_argument("--out", default=str(DEFAULT_PATH), help="where to write the DBC")
    ap.add_argument("--check", action="store_true",
                    help="do not write: exit 1 if the file differs from the table's DBC")
    args = ap.parse_args(argv)
    try:
        text = render(args.model)
    except ValueError as exc:
        print(f"dbcgen: {exc}", file=sys.stderr)
        return 2
    return write_or_check(Path(args.out), text, args.check, "dbcgen", "rmp_can.dbcgen")

if __name__ == "__main__":
    sys.exit(main())
