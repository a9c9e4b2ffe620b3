"""Outputs of the experiment: ``results.json`` (every number), figures like the paper's
Figs. 5-8 (PNG, matplotlib's Agg backend) and ``report.md`` with the paper's numbers beside
ours, paired differences over seeds with intervals, and the paper's claims judged on them.

``results.json`` holds only what the seeds determine (no times, no paths outside the output
directory), so the same seeds give the same file; the command, the machine and the wall
time go to ``run.json`` and the report.

Intervals: the mean over seeds with a two-sided 95% t-interval, and a 95% percentile
bootstrap interval (10,000 resamples of the seeds, generator seeded 0: deterministic).
Differences are *paired*: the same seed's two policies share demonstrations, practice goals,
test goals and emulator seeds, so each seed gives one difference.
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, cast

import numpy as np

from aopi_hw.experiment.evaluation import EXECUTION_RULES
from aopi_hw.experiment.protocol import PAPER, STRATEGIES
from aopi_hw.learning.tuning import WIDTH_BOUNDS
from aopi_hw.store.records import JSONDict

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["CLAIMS", "POLICIES", "aggregate", "interval", "machine", "write_figures",
           "write_outputs", "write_report"]

#: The four policies of the paper's figures, in its order of presentation.
POLICIES = ("baseline",) + STRATEGIES
LABELS = {"baseline": "Baseline", "advised": "A-OPI Advised", "hybrid": "A-OPI Hybrid",
          "teleoperation": "Teleoperation"}
COLOURS = {"baseline": "#7f7f7f", "advised": "#1f77b4", "hybrid": "#2ca02c",
           "teleoperation": "#d62728"}
#: Which policy of a strategy: validation-selected ("final") or at the end of the budget.
CHOICES = ("final", "last")

#: Test-set metrics summarised over seeds: (key, label, where: "test" or the checkpoint).
METRICS = (
    ("success_rate", "success (strict)", "test"),
    ("end_pose_success_rate", "success (end pose)", "test"),
    ("mean_position_error_m", "e_xy (m)", "test"),
    ("mean_heading_error_rad", "e_theta (rad)", "test"),
    ("n_points", "points in D", "cp"),
    ("n_executions_in_D", "executions in D", "cp"),
    ("practice_runs", "practice executions", "cp"),
)
_PAIRS = (("advised", "baseline"), ("hybrid", "baseline"), ("teleoperation", "baseline"),
          ("advised", "teleoperation"), ("hybrid", "teleoperation"), ("advised", "hybrid"))

#: The paper's qualitative claims (section V), fixed before the experiment is run. Each:
#: (id, text, (a, b), metric, kind, margin). ``kind``: "better" -- the 95% t-interval of the
#: paired difference a - b excludes 0 on the claimed side (sign: +1 bigger is better, -1
#: smaller); "not_worse" -- its worse end is within ``margin`` (non-inferiority);
#: "no_better" -- it includes 0 (no clear improvement).
CLAIMS: tuple[tuple[str, str, tuple[str, str], str, str, float], ...] = (
    ("C1", "A-OPI Advised succeeds more often than the baseline", ("advised", "baseline"),
     "success_rate", "better", 0.0),
    ("C2", "A-OPI Hybrid succeeds more often than the baseline", ("hybrid", "baseline"),
     "success_rate", "better", 0.0),
    ("C3", "Teleoperation succeeds more often than the baseline", ("teleoperation", "baseline"),
     "success_rate", "better", 0.0),
    ("C4", "A-OPI Advised succeeds more often than teleoperation", ("advised", "teleoperation"),
     "success_rate", "better", 0.0),
    ("C5", "A-OPI Hybrid succeeds more often than teleoperation", ("hybrid", "teleoperation"),
     "success_rate", "better", 0.0),
    ("C6", "A-OPI Advised succeeds no less often than teleoperation (margin 10 points)",
     ("advised", "teleoperation"), "success_rate", "not_worse", 0.10),
    ("C7", "A-OPI Hybrid succeeds no less often than teleoperation (margin 10 points)",
     ("hybrid", "teleoperation"), "success_rate", "not_worse", 0.10),
    ("C8", "A-OPI Advised has a smaller position error than the baseline",
     ("advised", "baseline"), "mean_position_error_m", "better", 0.0),
    ("C9", "A-OPI Hybrid has a smaller position error than the baseline",
     ("hybrid", "baseline"), "mean_position_error_m", "better", 0.0),
    ("C10", "Teleoperation has a smaller position error than the baseline",
     ("teleoperation", "baseline"), "mean_position_error_m", "better", 0.0),
    ("C11", "A-OPI Advised's position error is no worse than teleoperation's (margin 0.1 m)",
     ("advised", "teleoperation"), "mean_position_error_m", "not_worse", 0.10),
    ("C12", "A-OPI Advised has a smaller heading error than the baseline",
     ("advised", "baseline"), "mean_heading_error_rad", "better", 0.0),
    ("C13", "A-OPI Hybrid has a smaller heading error than the baseline",
     ("hybrid", "baseline"), "mean_heading_error_rad", "better", 0.0),
    ("C14", "A-OPI Advised has a smaller heading error than A-OPI Hybrid",
     ("advised", "hybrid"), "mean_heading_error_rad", "better", 0.0),
    ("C15", "Teleoperation does not clearly improve the heading error over the baseline",
     ("teleoperation", "baseline"), "mean_heading_error_rad", "no_better", 0.0),
    ("C16", "A-OPI Advised has a smaller final dataset than teleoperation",
     ("advised", "teleoperation"), "n_points", "better", 0.0),
    ("C17", "A-OPI Hybrid has a smaller final dataset than teleoperation",
     ("hybrid", "teleoperation"), "n_points", "better", 0.0),
)
#: Bigger is better for these metrics; smaller for the others.
_BIGGER_BETTER = {"success_rate", "end_pose_success_rate"}
BOOTSTRAP_RESAMPLES = 10_000


def interval(values: Sequence[float] | np.ndarray, confidence: float = 0.95) -> dict[str, object]:
    """Mean, the two-sided t-interval of the mean (``lo``/``hi``) and the percentile
    bootstrap interval (``boot_lo``/``boot_hi``); None where one value cannot give them."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    mean = float(np.mean(x)) if n else float("nan")
    if n < 2:
        return {"n": n, "mean": mean, "lo": None, "hi": None, "sd": None,
                "boot_lo": None, "boot_hi": None}
    from scipy import stats

    sd = float(np.std(x, ddof=1))
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    rng = np.random.default_rng(0)
    boots = x[rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))].mean(axis=1)
    q = (1 - confidence) / 2
    return {"n": n, "mean": mean, "lo": mean - half, "hi": mean + half, "sd": sd,
            "boot_lo": float(np.quantile(boots, q)), "boot_hi": float(np.quantile(boots, 1 - q))}


def _policy_cp(seed_res: JSONDict, policy: str, choice: str) -> JSONDict:
    """The checkpoint record of a policy (baseline: checkpoint 0)."""
    cp: JSONDict = (seed_res["baseline"]["checkpoint"] if policy == "baseline"
                          else seed_res[policy][choice])
    return cp


def _value(cp: JSONDict, key: str, where: str) -> float:
    return float(cp["test"][key] if where == "test" else cp[key])


def _judge(kind: str, sign: int, margin: float, iv: JSONDict) -> bool:
    lo, hi = iv["lo"], iv["hi"]
    if lo is None or hi is None:
        return False
    good_end, bad_end = (lo, hi) if sign > 0 else (-hi, -lo)  # in "bigger is better" terms
    if kind == "better":
        return bool(good_end > 0)
    if kind == "not_worse":
        return bool(good_end > -margin)
    if kind == "no_better":
        return bool(good_end <= 0)
    raise ValueError(kind)


def _claims(diff: JSONDict, per_seed_diff: JSONDict) -> list[JSONDict]:
    rows = []
    for cid, text, (a, b), key, kind, margin in CLAIMS:
        sign = 1 if key in _BIGGER_BETTER else -1
        iv = diff[f"{a}-{b}"][key]
        vals = np.asarray(per_seed_diff[f"{a}-{b}"][key], dtype=float)
        # leave one seed out: does the verdict rest on a single seed?
        loo = []
        for i in range(vals.size):
            rest = np.delete(vals, i)
            loo.append(_judge(kind, sign, margin, interval(rest)) if rest.size >= 2 else False)
        tol = 1e-9
        rows.append({"id": cid, "claim": text, "pair": f"{a}-{b}", "metric": key, "kind": kind,
                     "margin": margin, "holds": _judge(kind, sign, margin, iv),
                     "mean": iv["mean"], "lo": iv["lo"], "hi": iv["hi"],
                     "boot_lo": iv["boot_lo"], "boot_hi": iv["boot_hi"],
                     "seeds_better": int(np.sum(sign * vals > tol)),
                     "seeds_equal": int(np.sum(np.abs(vals) <= tol)),
                     "seeds_worse": int(np.sum(sign * vals < -tol)),
                     "holds_leaving_out_any_one_seed": bool(all(loo)) if loo else False,
                     "holds_leaving_out_some_seed": int(sum(loo))})
    return rows


def _late_successes(cps: list[JSONDict]) -> dict[str, object]:
    """Time-limit check: how many successes stopped in the last fifth of the time limit,
    and how many runs were cut by it (a longer limit could only change these)."""
    limit = EXECUTION_RULES.timeout_s
    n = late = timeouts = succ = 0
    for cp in cps:
        t = cp["test"]
        for ok, dur, end in zip(t["success"], t["duration_s"], t["end"], strict=True):
            n += 1
            succ += ok
            late += bool(ok and dur > 0.8 * limit)
            timeouts += end == "timeout"
    return {"runs": n, "successes": succ, "late_successes": late, "timeouts": timeouts,
            "timeout_s": limit}


def aggregate(per_seed: Sequence[JSONDict]) -> dict[str, object]:
    """Per policy and choice: each metric per seed and its intervals; paired differences;
    the claims; curves over the checkpoint schedule; bandwidths; effort; the time-limit
    check."""
    out: JSONDict = {"policies": {}, "differences": {}, "claims": {}, "curves": {},
                           "widths": {}, "effort": {}, "time_limit": {}}
    for choice in CHOICES:
        pol: JSONDict = {}
        for p in POLICIES:
            entry: JSONDict = {}
            for key, _, where in METRICS:
                vals = [_value(_policy_cp(r, p, choice), key, where) for r in per_seed]
                entry[key] = {"per_seed": vals, **interval(vals)}
            vals = [float(_policy_cp(r, p, choice)["validation"]["success_rate"]) for r in per_seed]
            entry["validation_success_rate"] = {"per_seed": vals, **interval(vals)}
            pol[p] = entry
        out["policies"][choice] = pol
        diffs: JSONDict = {}
        raw: JSONDict = {}
        for a, b in _PAIRS:
            d: JSONDict = {}
            rd: JSONDict = {}
            for key, _, where in METRICS:
                vals = [_value(_policy_cp(r, a, choice), key, where)
                        - _value(_policy_cp(r, b, choice), key, where) for r in per_seed]
                d[key] = {"per_seed": vals, **interval(vals)}
                rd[key] = vals
            diffs[f"{a}-{b}"] = d
            raw[f"{a}-{b}"] = rd
        out["differences"][choice] = diffs
        out["claims"][choice] = _claims(diffs, raw)
        out["time_limit"][choice] = {
            p: _late_successes([_policy_cp(r, p, choice) for r in per_seed]) for p in POLICIES}
    for s in STRATEGIES:
        n_cp = min(len(r[s]["checkpoints"]) for r in per_seed)
        curve = []
        for k in range(n_cp):
            cps = [r[s]["checkpoints"][k] for r in per_seed]
            row: JSONDict = {}
            for key, _, where in METRICS:
                row[key] = interval([_value(c, key, where) for c in cps])
            row["validation_success_rate"] = interval(
                [c["validation"]["success_rate"] for c in cps])
            curve.append(row)
        out["curves"][s] = curve
        # effort up to the final and the last policy, and which rules/operators were used
        eff: JSONDict = {}
        for choice in CHOICES:
            e: JSONDict = {}
            for key in ("reviews", "operator_applications", "advised_points", "teleop_demos",
                        "teleop_s"):
                e[key] = interval([float(r[s][choice]["effort"][key]) for r in per_seed])
            eff[choice] = e
        ops: dict[str, int] = {}
        rules: dict[str, int] = {}
        per_exec: list[int] = []
        for r in per_seed:
            for k, v in r[s]["last"]["effort"]["ops"].items():
                ops[k] = ops.get(k, 0) + v
            for k, v in r[s]["last"]["effort"]["rules"].items():
                rules[k] = rules.get(k, 0) + v
            per_exec += [len(x.get("advice", [])) for x in r[s]["practice"]
                         if x["mode"] == "advice"]
        eff["ops"] = dict(sorted(ops.items(), key=lambda kv: int(kv[0])))
        eff["rules"] = dict(sorted(rules.items()))
        eff["advice_per_reviewed_execution"] = {str(k): per_exec.count(k)
                                                for k in sorted(set(per_exec))}
        out["effort"][s] = eff
    out["widths"] = _widths_table(per_seed)
    return out


def _widths_table(per_seed: Sequence[JSONDict]) -> dict[str, object]:
    """Kernel widths (m^2, rad, rad) per seed: baseline, and each strategy's final and last
    policy; how many sit at a bound of :data:`WIDTH_BOUNDS`."""
    rows = []
    at_bound = {k: [0, 0, 0]
                for k in ("baseline", *[f"{s}_{c}" for s in STRATEGIES for c in CHOICES])}
    n = 0
    for r in per_seed:
        row = {"seed": r["seed"], "baseline": r["baseline"]["checkpoint"]["widths"]}
        for s in STRATEGIES:
            for c in CHOICES:
                row[f"{s}_{c}"] = r[s][c]["widths"]
        rows.append(row)
        n += 1
        for k in at_bound:
            for d, h in enumerate(row[k]):
                lo, hi = WIDTH_BOUNDS[d]
                at_bound[k][d] += int(abs(h - lo) < 1e-6 * lo or abs(h - hi) < 1e-6 * hi)
    return {"bounds": [list(b) for b in WIDTH_BOUNDS], "per_seed": rows, "at_bound": at_bound,
            "n_seeds": n}


# ----------------------------------------------------------------------------- figures
def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "figure.dpi": 100, "savefig.dpi": 100,
                         "svg.hashsalt": "aopi", "path.simplify": True})
    return plt


def _err(iv: JSONDict, scale: float = 1.0) -> np.ndarray:
    if iv["lo"] is None:
        return np.zeros((2, 1))
    return scale * np.array([[iv["mean"] - iv["lo"]], [iv["hi"] - iv["mean"]]])


def write_figures(summary: JSONDict, per_seed: Sequence[JSONDict],
                  out: Path) -> list[Path]:
    """fig5_success.png, fig6_final_errors.png, fig7_intermediate.png, fig8_dataset_size.png."""
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    pol = summary["policies"]["final"]
    paths = []
    x = np.arange(len(POLICIES))
    n_seeds = len(per_seed)

    # Fig. 5: success of the final policies, both rules (mean, 95% CI) beside the paper's
    fig, ax = plt.subplots(figsize=(6.2, 3.3))
    w = 0.27
    for i, p in enumerate(POLICIES):
        for k, (key, alpha, hatch, lab) in enumerate((
                ("success_rate", 1.0, None, "ours, strict"),
                ("end_pose_success_rate", 0.55, "..", "ours, end pose"))):
            iv = pol[p][key]
            ax.bar(i + (k - 1) * w, 100 * iv["mean"], w, color=COLOURS[p], alpha=alpha, hatch=hatch,
                   yerr=_err(iv, 100), capsize=2, label=lab if i == 0 else None, edgecolor="k",
                   linewidth=0.3)
            ax.text(i + (k - 1) * w, 1, f"{100 * iv['mean']:.0f}", ha="center", va="bottom",
                    fontsize=7)
        ax.bar(i + w, 100 * PAPER[p]["success"], w, color="w", hatch="//", edgecolor=COLOURS[p],
               linewidth=0.8, label="paper" if i == 0 else None)
        ax.text(i + w, 1, f"{100 * PAPER[p]['success']:.0f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [LABELS[p] for p in POLICIES])
    ax.set_ylabel("test-set success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"Fig. 5: test-set success of the final policies ({n_seeds} seeds, 95% CI)")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out / "fig5_success.png", plt))

    # Fig. 6: final errors
    fig, axs = plt.subplots(1, 2, figsize=(7.0, 3.0))
    for ax, key, lab in ((axs[0], "mean_position_error_m", "mean e_xy (m)"),
                         (axs[1], "mean_heading_error_rad", "mean e_theta (rad)")):
        for i, p in enumerate(POLICIES):
            iv = pol[p][key]
            ax.bar(i, iv["mean"], 0.6, color=COLOURS[p], yerr=_err(iv), capsize=3)
            for s in iv["per_seed"]:
                ax.plot(i, s, ".", color="k", ms=3)
        ax.set_xticks(x, [LABELS[p].replace("A-OPI ", "") for p in POLICIES])
        ax.set_ylabel(lab)
    fig.suptitle("Fig. 6: test-set error of the final policies (bars: mean, 95% CI; dots: seeds)")
    fig.tight_layout()
    paths.append(_save(fig, out / "fig6_final_errors.png", plt))

    # Fig. 7: intermediate policies against practice executions, executions in D, points in D
    xs = (("practice_runs", "practice executions"),
          ("n_executions_in_D", "executions contributing to D"), ("n_points", "points in D"))
    ys = (("mean_position_error_m", "mean e_xy (m)"),
          ("mean_heading_error_rad", "mean e_theta (rad)"),
          ("success_rate", "success, strict"))
    fig, axs = plt.subplots(len(ys), len(xs), figsize=(10.0, 7.5), sharey="row")
    for col, (xk, xl) in enumerate(xs):
        for row, (yk, yl) in enumerate(ys):
            ax = axs[row][col]
            for s in STRATEGIES:
                for r in per_seed if col == 0 else ():  # seeds in the first column only
                    cps = r[s]["checkpoints"]
                    ax.plot([_value(c, xk, "cp") for c in cps], [c["test"][yk] for c in cps], "-",
                            color=COLOURS[s], alpha=0.15, lw=0.7)
                curve = summary["curves"][s]
                mx = [c[xk]["mean"] for c in curve]
                my = [c[yk]["mean"] for c in curve]
                ax.plot(mx, my, "o-", color=COLOURS[s], lw=2, ms=3, label=LABELS[s])
                if xk == "practice_runs":
                    lo = [c[yk]["lo"] if c[yk]["lo"] is not None else c[yk]["mean"] for c in curve]
                    hi = [c[yk]["hi"] if c[yk]["hi"] is not None else c[yk]["mean"] for c in curve]
                    ax.fill_between(mx, lo, hi, color=COLOURS[s], alpha=0.12, lw=0)
            if col == 0:
                ax.set_ylabel(yl)
            if row == len(ys) - 1:
                ax.set_xlabel(xl)
    axs[0][0].legend(fontsize=7)
    fig.suptitle("Fig. 7: intermediate policies on the test set (thick: mean over seeds at each "
                 "checkpoint; left: thin lines are seeds, band the 95% CI)")
    fig.tight_layout()
    paths.append(_save(fig, out / "fig7_intermediate.png", plt))

    # Fig. 8: dataset size growth
    fig, ax = plt.subplots(figsize=(5.2, 3.2))
    for s in STRATEGIES:
        for r in per_seed:
            cps = r[s]["checkpoints"]
            ax.plot([c["n_executions_in_D"] for c in cps], [c["n_points"] for c in cps], ".-",
                    color=COLOURS[s], alpha=0.2, lw=0.7, ms=2)
        curve = summary["curves"][s]
        ax.plot([c["n_executions_in_D"]["mean"] for c in curve],
                [c["n_points"]["mean"] for c in curve],
                "o-", color=COLOURS[s], lw=2, ms=3, label=LABELS[s])
    ax.set_xlabel("executions contributing to D")
    ax.set_ylabel("points in D")
    ax.set_title("Fig. 8: dataset size growth")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(_save(fig, out / "fig8_dataset_size.png", plt))
    return paths


def _save(fig: Figure, path: Path, plt: ModuleType) -> Path:
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- report
def machine() -> dict[str, object]:
    return {"platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count()}


def _fmt(iv: JSONDict, scale: float = 1.0, digits: int = 2, unit: str = "") -> str:
    m = iv["mean"] * scale
    if iv.get("lo") is None:
        return f"{m:.{digits}f}{unit}"
    return f"{m:.{digits}f}{unit} [{iv['lo'] * scale:.{digits}f}, {iv['hi'] * scale:.{digits}f}]"


def _claim_scale(metric: str) -> tuple[float, int, str]:
    if metric in _BIGGER_BETTER:
        return 100.0, 0, " pts"
    if metric == "n_points":
        return 1.0, 0, ""
    return 1.0, 3, ""


def _final_table(pol: JSONDict, with_paper: bool) -> list[str]:
    head = ("| policy | success (strict) | success (end pose) | e_xy (m) | e_theta (rad) "
            "| executions in D | points in D | practice executions |")
    if with_paper:
        head = "| policy | success, paper " + head[len("| policy "):] + " executions in D, paper |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for p in POLICIES:
        e = pol[p]
        row = [LABELS[p]]
        if with_paper:
            row.append(f"{100 * PAPER[p]['success']:.0f}%")
        row += [_fmt(e["success_rate"], 100, 0, "%"), _fmt(e["end_pose_success_rate"], 100, 0, "%"),
                _fmt(e["mean_position_error_m"], 1, 3), _fmt(e["mean_heading_error_rad"], 1, 3),
                _fmt(e["n_executions_in_D"], 1, 1), _fmt(e["n_points"], 1, 0),
                _fmt(e["practice_runs"], 1, 1)]
        if with_paper:
            row.append(str(PAPER[p]["executions"]))
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _claims_table(claims_final: list[JSONDict],
                 claims_last: list[JSONDict]) -> list[str]:
    lines = ["| | claim | final policies: holds | mean difference [95% t] {bootstrap} "
             "| seeds better/equal/worse "
             "| holds without any one seed | last policies: holds | mean difference [95% t] |",
             "|---|---|---|---|---|---|---|---|"]
    for c, cl in zip(claims_final, claims_last, strict=True):  # both one row per CLAIMS entry
        sc, dg, unit = _claim_scale(c["metric"])

        def cell(x: JSONDict, boot: bool,
                 sc: float = sc, dg: int = dg, unit: str = unit) -> str:
            s = _fmt({"mean": x["mean"], "lo": x["lo"], "hi": x["hi"]}, sc, dg, unit)
            if boot and x["boot_lo"] is not None:
                s += f" {{{x['boot_lo'] * sc:.{dg}f}, {x['boot_hi'] * sc:.{dg}f}}}"
            return s
        lines.append(f"| {c['id']} | {c['claim']} | {'yes' if c['holds'] else '**no**'} "
                     f"| {cell(c, True)} "
                     f"| {c['seeds_better']}/{c['seeds_equal']}/{c['seeds_worse']} "
                     f"| {'yes' if c['holds_leaving_out_any_one_seed'] else 'no'} "
                     f"| {'yes' if cl['holds'] else '**no**'} | {cell(cl, False)} |")
    return lines


def _verdict(final: list[JSONDict], last: list[JSONDict]) -> list[str]:
    """The claims in plain words: which hold, which do not, on both choices of policy."""
    lines = []
    for title, rows in (("final (validation-selected) policies", final),
                        ("last policies (no selection)", last)):
        held = [c for c in rows if c["holds"]]
        not_held = [c for c in rows if not c["holds"]]
        lines.append(f"- On the {title}: **hold** -- "
                     + ("; ".join(f"{c['id']} {c['claim']}" for c in held) if held else "none")
                     + ". **Do not hold** -- "
                     + ("; ".join(f"{c['id']} {c['claim']}" for c in not_held)
                        if not_held else "none")
                     + ".")
    fragile = [c["id"] for c in final if c["holds"] and not c["holds_leaving_out_any_one_seed"]]
    if fragile:
        lines.append(f"- Held on the final policies but not with every single seed left out "
                     f"(rests on one seed): {', '.join(fragile)}.")
    return lines


def write_report(results: JSONDict, run: JSONDict, out: Path,
                 figures: Sequence[Path]) -> Path:
    """``report.md``: paper beside ours, paired differences, the claims, curves, bandwidths,
    effort, per-seed numbers, the time-limit check and how it was made."""
    s = results["summary"]
    seeds = results["seeds"]
    cfg = results["config"]
    pre = run.get("preregistration") or {}
    held_f = [c for c in s["claims"]["final"] if c["holds"]]
    lines = [
        "# A-OPI experiment on the emulated RMP: baseline, advised, hybrid, teleoperation",
        "",
        f"Seeds {', '.join(map(str, seeds))} ({len(seeds)} paired seeds"
        + (f"; pre-registered {pre.get('written_utc', '')} in `preregistration.json`"
           if pre else "")
        + "). Means over seeds with a 95% t-interval in brackets. **Success is strict**: the "
        "execution ended with the robot brought to rest by the policy with e_xy < 1 m and "
        "e_theta < pi/2 (ground truth); a run still moving at the "
        f"{EXECUTION_RULES.timeout_s:.0f} s limit failed. The end-pose rule (bounds only, "
        f"however the run ended) is beside it. {cfg['n_test_goals']} test goals per seed, never "
        "practised, never used for a choice; the final policy of a strategy is its checkpoint "
        f"with the best score on {cfg['n_validation_goals']} separate validation goals; the "
        "last policy is its checkpoint at the end of the budget.",
        "",
        f"**In one line:** {len(held_f)} of the paper's {len(s['claims']['final'])} claims hold on "
        "the validation-selected final policies: "
        + (", ".join(c["id"] for c in held_f) if held_f else "none") + " (table below).",
        "",
        *_verdict(s["claims"]["final"], s["claims"]["last"]),
        "",
        "## Final policies (validation-selected), with the paper's numbers",
        "",
        *_final_table(s["policies"]["final"], True),
        "",
        "## Last policies (end of the budget: no selection at all)",
        "",
        *_final_table(s["policies"]["last"], False),
        "",
        "## The paper's claims, judged on paired differences over seeds",
        "",
        "Fixed before running (`aopi_hw.experiment.report.CLAIMS`). *better*: the 95% "
        "t-interval of the paired difference excludes 0 on the claimed side; *no worse*: its "
        "worse end is within the stated margin; *does not clearly improve*: it includes 0. "
        "Success differences are in percentage points. \"Holds without any one seed\": the "
        "verdict is the same with each seed left out in turn.",
        "",
        *_claims_table(s["claims"]["final"], s["claims"]["last"]),
        "",
    ]
    # curves
    lines += ["## Intermediate policies (test set, mean over seeds at each checkpoint)", "",
              "| strategy | " + " | ".join(f"@{int(round(c['practice_runs']['mean']))}"
                                            for c in s["curves"][STRATEGIES[0]]) + " |",
              "|---|" + "---|" * len(s["curves"][STRATEGIES[0]])]
    for st in STRATEGIES:
        cells = [f"{100 * c['success_rate']['mean']:.0f}% / "
                 f"{c['mean_heading_error_rad']['mean']:.2f} / "
                 f"{c['n_points']['mean']:.0f}" for c in s["curves"][st]]
        lines.append(f"| {LABELS[st]} | " + " | ".join(cells) + " |")
    lines += ["", "Cells: strict success / mean e_theta (rad) / points in D, after that many "
              "practice executions (Fig. 7 plots these against executions and points in D).", ""]
    # effort
    lines += ["## Teacher effort", "",
              "| strategy | policy | reviews | operator applications | advised points "
              "| teleoperation demonstrations | teleoperation s |", "|---|---|---|---|---|---|---|"]
    for st in STRATEGIES:
        for choice in CHOICES:
            e = s["effort"][st][choice]
            lines.append(f"| {LABELS[st]} | {choice} | {_fmt(e['reviews'], 1, 1)} "
                         f"| {_fmt(e['operator_applications'], 1, 1)} "
                         f"| {_fmt(e['advised_points'], 1, 0)} "
                         f"| {_fmt(e['teleop_demos'], 1, 1)} | {_fmt(e['teleop_s'], 1, 0)} |")
    lines += ["", "Operators used (all seeds, to the end of the budget; op: applications) and "
              "pieces of advice per reviewed execution:", ""]
    for st in ("advised", "hybrid"):
        e = s["effort"][st]
        lines.append(f"- {LABELS[st]}: ops {json.dumps(e['ops'])}; pieces per execution "
                     f"{json.dumps(e['advice_per_reviewed_execution'])}; "
                     f"rules {json.dumps(e['rules'])}")
    lines += [""]
    # widths
    wt = s["widths"]
    lines += ["## Bandwidths (kernel widths h = 1/sqrt(Sigma^-1): z0 m^2, z1 rad, z2 rad)", "",
              f"Tuned by leave-one-demonstration-out CV on the demonstrations only, within "
              f"{wt['bounds']} (docs/learning.md); advice never moves them, so the advised "
              "strategy keeps the baseline's widths. Per seed: baseline, then each strategy's "
              "final / last policy.", "",
              "| seed | baseline | advised final / last | hybrid final / last "
              "| teleoperation final / last |",
              "|---|---|---|---|---|"]

    def h(v: list[float]) -> str:
        return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"
    for row in wt["per_seed"]:
        lines.append(f"| {row['seed']} | {h(row['baseline'])} | "
                     + " | ".join(f"{h(row[f'{st}_final'])} / {h(row[f'{st}_last'])}"
                                  for st in STRATEGIES) + " |")
    lines += ["", "At a bound (seeds, per dimension z0/z1/z2): "
              + "; ".join(f"{k} {v}" for k, v in wt["at_bound"].items()), ""]
    # per seed
    lines += ["## Per seed (final policies; test set)", "",
              "| seed | " + " | ".join(f"{LABELS[p]} strict / end pose / e_theta / points"
                                       for p in POLICIES)
              + " |", "|---|" + "---|" * len(POLICIES)]
    pf = s["policies"]["final"]
    for i, seed in enumerate(seeds):
        cells = [f"{100 * pf[p]['success_rate']['per_seed'][i]:.0f}% / "
                 f"{100 * pf[p]['end_pose_success_rate']['per_seed'][i]:.0f}% / "
                 f"{pf[p]['mean_heading_error_rad']['per_seed'][i]:.2f} / "
                 f"{pf[p]['n_points']['per_seed'][i]:.0f}" for p in POLICIES]
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    # time limit
    lines += ["", "## Is a result an artefact of the time limit?", "",
              "Test runs of the final policies: successes, successes that came to rest in the last "
              f"fifth of the {EXECUTION_RULES.timeout_s:.0f} s limit (a shorter limit would have "
              "failed them), and runs the limit cut (a longer one could have saved some).", "",
              "| policy | runs | successes | late successes | timeouts |", "|---|---|---|---|---|"]
    for p in POLICIES:
        t = s["time_limit"]["final"][p]
        lines.append(f"| {LABELS[p]} | {t['runs']} | {t['successes']} | {t['late_successes']} "
                     f"| {t['timeouts']} |")
    lines += ["", "## Figures", ""]
    for f in figures:
        lines.append(f"![{f.stem}]({f.name})")
        lines.append("")
    m = run.get("machine", {})
    lines += [
        "## How this was made", "",
        "```", run.get("command", "aopi experiment"), "```", "",
        *([f"(merged from {len(run['parts'])} runs of disjoint seeds: "
           + ", ".join(f"{r.get('wall_s', 0):.0f} s" for r in run["parts"]) + ")", ""]
          if run.get("parts") else []),
        f"- protocol: {json.dumps(cfg, sort_keys=True)}",
        f"- machine: {m.get('platform')}, Python {m.get('python')}, {m.get('cpu_count')} CPUs "
        f"({m.get('processor')})",
        (f"- on the dask cluster at {run['scheduler']} ({run.get('workers')} workers)"
         if run.get("scheduler") else f"- jobs: {run.get('jobs')}")
        + f", wall time: {run.get('wall_s', float('nan')):.0f} s"
        + (f" ({run['cpu_s']:.0f} CPU s in the workers)" if run.get("cpu_s") else "")
        + (f", started {run['started_utc']}" if run.get("started_utc") else "")
        + (f"; load average at the end {run['load_average']}" if run.get("load_average") else ""),
        *([f"- code: {pre['code']}"] if pre.get("code") else []),
        "- every number is in `results.json`; the datasets are in `seed*/`.",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _jsonable(x: object) -> object:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_outputs(per_seed: Sequence[JSONDict], config: JSONDict, run: JSONDict,
                  out: Path, *, figures: bool = True) -> JSONDict:
    """Write results.json, run.json, the figures and report.md into ``out``; the results."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    per_seed = sorted(per_seed, key=lambda r: r["seed"])
    results = cast("JSONDict", _jsonable(  # a dict made JSON-able is a dict
        {"config": config, "seeds": [r["seed"] for r in per_seed],
         "paper": PAPER, "claims": [list(c) for c in CLAIMS],
         "summary": aggregate(per_seed), "per_seed": list(per_seed)}))
    (out / "results.json").write_text(
        json.dumps(results, sort_keys=True, separators=(",", ":")) + "\n", encoding="utf-8")
    (out / "run.json").write_text(json.dumps(_jsonable(run), indent=1, sort_keys=True) + "\n",
                                  encoding="utf-8")
    figs = write_figures(results["summary"], results["per_seed"], out) if figures else []
    write_report(results, run, out, figs)
    return results


def rewrite(outs: Path | Sequence[Path], dest: Path | None = None) -> Path:
    """Redraw the figures and the report from ``results.json`` and ``run.json`` of one or
    more output directories (several: batches of other seeds with the same protocol, merged
    seed by seed) into ``dest`` (default: the only ``out``), without running anything."""
    dirs = [Path(outs)] if isinstance(outs, (str, os.PathLike)) else [Path(o) for o in outs]
    if dest is None:
        if len(dirs) != 1:
            raise ValueError("merging several output directories needs a destination")
        dest = dirs[0]
    dest = Path(dest)
    parts = [(json.loads((d / "results.json").read_text(encoding="utf-8")),
              json.loads((d / "run.json").read_text(encoding="utf-8"))) for d in dirs]
    results = parts[0][0]
    per_seed: dict[int, JSONDict] = {}
    for res, _ in parts:
        if res["config"] != results["config"]:
            raise ValueError("cannot merge runs with different protocols: "
                             f"{res['config']} != {results['config']}")
        for r in res["per_seed"]:
            if r["seed"] in per_seed:
                raise ValueError(f"seed {r['seed']} is in more than one run")
            per_seed[r["seed"]] = r
    results["per_seed"] = [per_seed[k] for k in sorted(per_seed)]
    results["seeds"] = sorted(per_seed)
    results["claims"] = _jsonable([list(c) for c in CLAIMS])
    results["summary"] = _jsonable(aggregate(results["per_seed"]))  # this code's summary
    run = parts[0][1] if len(parts) == 1 else {
        "parts": [r for _, r in parts], "machine": parts[0][1].get("machine", {}),
        "jobs": parts[0][1].get("jobs"),
        "wall_s": float(sum(r.get("wall_s", 0.0) for _, r in parts)),
        "command": "\n".join(r.get("command", "") for _, r in parts)}
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "results.json").write_text(
        json.dumps(results, sort_keys=True, separators=(",", ":")) + "\n", encoding="utf-8")
    (dest / "run.json").write_text(json.dumps(run, indent=1, sort_keys=True) + "\n",
                                   encoding="utf-8")
    figs = write_figures(results["summary"], results["per_seed"], dest)
    return write_report(results, run, dest, figs)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aopi_hw.experiment.report OUT [OUT...] [--to DEST]``: redraw figures and
    the report (several OUTs: merge batches of different seeds)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m aopi_hw.experiment.report",
                                description=main.__doc__)
    p.add_argument("outs", nargs="+", type=Path, help="output directories of aopi experiment")
    p.add_argument("--to", type=Path, default=None, help="destination (default: the only OUT)")
    args = p.parse_args(argv)
    print(rewrite(args.outs, args.to))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
