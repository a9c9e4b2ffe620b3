"""Outputs of the experiment: ``results.json`` (every number), figures like the paper's
Figs. 5-8 (PNG, matplotlib's Agg backend) and ``report.md`` with the paper's numbers beside
ours and the spread over seeds (mean and a 95% interval from the t-distribution).

``results.json`` holds only what the seeds determine (no times, no paths outside the output
directory), so the same seeds give the same file; the command, the machine and the wall
time go to ``run.json`` and the report.
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aopi_hw.experiment.protocol import PAPER, STRATEGIES

__all__ = ["POLICIES", "aggregate", "interval", "machine", "write_figures", "write_outputs",
           "write_report"]

#: The four policies of the paper's figures, in its order of presentation.
POLICIES = ("baseline",) + STRATEGIES
LABELS = {"baseline": "Baseline", "advised": "A-OPI Advised", "hybrid": "A-OPI Hybrid",
          "teleoperation": "Teleoperation"}
COLOURS = {"baseline": "#7f7f7f", "advised": "#1f77b4", "hybrid": "#2ca02c",
           "teleoperation": "#d62728"}

#: Final-policy metrics summarised over seeds: (key in the evaluation record, label).
METRICS = (
    ("success_rate", "success"),
    ("mean_position_error_m", "e_xy (m)"),
    ("mean_heading_error_rad", "e_theta (rad)"),
    ("n_points", "dataset points"),
    ("n_executions_in_D", "executions in D"),
)


def interval(values: Sequence[float], confidence: float = 0.95) -> dict[str, Any]:
    """Mean and the two-sided t-interval of the mean (``lo``/``hi`` None for one value)."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    mean = float(np.mean(x)) if n else float("nan")
    if n < 2:
        return {"n": n, "mean": mean, "lo": None, "hi": None, "sd": None}
    from scipy import stats

    sd = float(np.std(x, ddof=1))
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "lo": mean - half, "hi": mean + half, "sd": sd}


def _final(seed_res: dict[str, Any], policy: str) -> dict[str, Any]:
    if policy == "baseline":
        return seed_res["baseline"]["evaluation"]
    return seed_res[policy]["final"]


def aggregate(per_seed: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per policy: each metric per seed and its mean/interval; paired differences; the
    paper's qualitative claims checked against the intervals of the paired differences."""
    out: dict[str, Any] = {"policies": {}, "differences": {}, "claims": []}
    for pol in POLICIES:
        entry: dict[str, Any] = {}
        for key, _ in METRICS:
            vals = [float(_final(r, pol)[key]) for r in per_seed]
            entry[key] = {"per_seed": vals, **interval(vals)}
        if pol != "baseline":
            for key in ("practice_runs", "improvements"):
                vals = [float(r[pol][key]) for r in per_seed]
                entry[key] = {"per_seed": vals, **interval(vals)}
            for key, _ in METRICS:  # the last evaluated policy (no best-of selection)
                vals = [float(r[pol]["last"][key]) for r in per_seed]
                entry["last_" + key] = {"per_seed": vals, **interval(vals)}
            for key in ("operator_applications", "advised_points", "teleop_demos", "teleop_s"):
                vals = [float(_final(r, pol)["effort"][key]) for r in per_seed]
                entry["effort_" + key] = {"per_seed": vals, **interval(vals)}
        out["policies"][pol] = entry
    pairs = [("advised", "baseline"), ("hybrid", "baseline"), ("teleoperation", "baseline"),
             ("advised", "teleoperation"), ("hybrid", "teleoperation")]
    for a, b in pairs:
        d: dict[str, Any] = {}
        for key, _ in METRICS:
            vals = [float(_final(r, a)[key]) - float(_final(r, b)[key]) for r in per_seed]
            d[key] = {"per_seed": vals, **interval(vals)}
        out["differences"][f"{a}-{b}"] = d
    out["claims"] = _claims(out["differences"])
    return out


def _claims(diff: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's qualitative claims, each judged on the paired difference over seeds:
    "clearly" = the 95% interval excludes 0 in the claimed direction; "match or beat" = the
    mean is on the claimed side or the interval includes 0 (no evidence of worse)."""
    def clearly(key: str, pair: str, sign: int) -> dict[str, Any]:
        iv = diff[pair][key]
        lo, hi = iv["lo"], iv["hi"]
        bound = (lo if sign > 0 else hi)
        held = bound is not None and sign * bound > 0
        return {"holds": bool(held), "mean": iv["mean"], "lo": lo, "hi": hi}

    def no_worse(key: str, pair: str, sign: int) -> dict[str, Any]:
        iv = diff[pair][key]
        lo, hi = iv["lo"], iv["hi"]
        worse_bound = hi if sign > 0 else lo  # the interval's end on the claimed side
        held = sign * iv["mean"] >= 0 or (worse_bound is not None and sign * worse_bound >= 0)
        return {"holds": bool(held), "mean": iv["mean"], "lo": lo, "hi": hi}

    rows = []
    for s in ("advised", "hybrid"):
        rows.append({"claim": f"{LABELS[s]} beats the baseline clearly on success",
                     **clearly("success_rate", f"{s}-baseline", +1)})
        rows.append({"claim": f"{LABELS[s]} beats the baseline clearly on heading error",
                     **clearly("mean_heading_error_rad", f"{s}-baseline", -1)})
        rows.append({"claim": f"{LABELS[s]} matches or beats teleoperation on success",
                     **no_worse("success_rate", f"{s}-teleoperation", +1)})
        rows.append({"claim": f"{LABELS[s]} matches or beats teleoperation on heading error",
                     **no_worse("mean_heading_error_rad", f"{s}-teleoperation", -1)})
        rows.append({"claim": f"{LABELS[s]} has a smaller final dataset than teleoperation",
                     **clearly("n_points", f"{s}-teleoperation", -1)})
    return rows


# ----------------------------------------------------------------------------- figures
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "figure.dpi": 100, "savefig.dpi": 100,
                         "svg.hashsalt": "aopi", "path.simplify": True})
    return plt


def _err(iv: dict[str, Any]) -> list[list[float]]:
    if iv["lo"] is None:
        return [[0.0], [0.0]]
    return [[iv["mean"] - iv["lo"]], [iv["hi"] - iv["mean"]]]


def _step_mean(curves: list[tuple[np.ndarray, np.ndarray]], grid: np.ndarray) -> np.ndarray:
    """Mean over seeds of each seed's curve held constant after each evaluation, where at
    least half the seeds have a value (a seed has none before its first evaluation at that
    x or after it stopped): fewer seeds would show one seed's luck as the trend."""
    vals = []
    for x, y in curves:
        idx = np.searchsorted(x, grid, side="right") - 1
        v = np.where((idx >= 0) & (grid <= x[-1]), y[np.clip(idx, 0, len(y) - 1)], np.nan)
        vals.append(v)
    arr = np.asarray(vals, dtype=float)
    with np.errstate(all="ignore"):
        cnt = np.sum(~np.isnan(arr), axis=0)
        need = max(1, math.ceil(len(curves) / 2))
        mean = np.where(cnt >= need, np.nansum(arr, axis=0) / np.maximum(cnt, 1), np.nan)
    return mean


def _curve(r: dict[str, Any], key: str, x_key: str = "n_executions_in_D") -> tuple[np.ndarray, np.ndarray]:
    xs = np.array([c[x_key] for c in r["curve"]], dtype=float)
    ys = np.array([c[key] for c in r["curve"]], dtype=float)
    return xs, ys


def write_figures(summary: dict[str, Any], per_seed: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """fig5_success.png, fig6_final_errors.png, fig7_intermediate.png, fig8_dataset_size.png."""
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    pol = summary["policies"]
    paths = []
    x = np.arange(len(POLICIES))
    n_seeds = len(per_seed)

    # Fig. 5: success of the final policies, ours (mean, 95% CI) beside the paper's
    fig, ax = plt.subplots(figsize=(5.2, 3.2))
    w = 0.38
    for i, p in enumerate(POLICIES):
        iv = pol[p]["success_rate"]
        ax.bar(i - w / 2, 100 * iv["mean"], w, color=COLOURS[p],
               yerr=100 * np.asarray(_err(iv)), capsize=3, label="ours" if i == 0 else None)
        ax.bar(i + w / 2, 100 * PAPER[p]["success"], w, color=COLOURS[p], alpha=0.35, hatch="//",
               edgecolor="k", linewidth=0.5, label="paper" if i == 0 else None)
        ax.text(i - w / 2, 2, f"{100 * iv['mean']:.0f}", ha="center", va="bottom", fontsize=8, color="w")
        ax.text(i + w / 2, 2, f"{100 * PAPER[p]['success']:.0f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, [LABELS[p] for p in POLICIES])
    ax.set_ylabel("test-set success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"Fig. 5: test-set success (ours: mean, 95% CI, {n_seeds} seeds)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    paths.append(_save(fig, out / "fig5_success.png", plt))

    # Fig. 6: final errors
    fig, axs = plt.subplots(1, 2, figsize=(7.0, 3.0))
    for ax, key, lab in ((axs[0], "mean_position_error_m", "mean e_xy (m)"),
                         (axs[1], "mean_heading_error_rad", "mean e_theta (rad)")):
        for i, p in enumerate(POLICIES):
            iv = pol[p][key]
            ax.bar(i, iv["mean"], 0.6, color=COLOURS[p], yerr=np.asarray(_err(iv)), capsize=3)
            for s in iv["per_seed"]:
                ax.plot(i, s, ".", color="k", ms=3)
        ax.set_xticks(x, [LABELS[p].replace("A-OPI ", "") for p in POLICIES])
        ax.set_ylabel(lab)
    fig.suptitle("Fig. 6: test-set error of the final policies (bars: mean, 95% CI; dots: seeds)")
    fig.tight_layout()
    paths.append(_save(fig, out / "fig6_final_errors.png", plt))

    # Fig. 7: intermediate policies against the executions contributing to D
    fig, axs = plt.subplots(3, 1, figsize=(6.0, 7.0), sharex=True)
    xmax = max(c["n_executions_in_D"] for r in per_seed for s in STRATEGIES for c in r[s]["curve"])
    grid = np.arange(0, xmax + 1, dtype=float)
    for ax, key, lab in ((axs[0], "mean_position_error_m", "mean e_xy (m)"),
                         (axs[1], "mean_heading_error_rad", "mean e_theta (rad)"),
                         (axs[2], "success_rate", "success")):
        for s in STRATEGIES:
            curves = [_curve(r[s], key) for r in per_seed]
            for cx, cy in curves:
                ax.plot(cx, cy, "-", color=COLOURS[s], alpha=0.25, lw=0.8)
            ax.plot(grid, _step_mean(curves, grid), "-", color=COLOURS[s], lw=2, label=LABELS[s],
                    drawstyle="steps-post")
        ax.set_ylabel(lab)
    axs[0].legend(fontsize=8)
    axs[2].set_xlabel("executions contributing to D (demonstrations + advised executions)")
    fig.suptitle("Fig. 7: intermediate policies on the test set\n(thin: seeds; thick: mean "
                 "where at least half the seeds are still running)")
    fig.tight_layout()
    paths.append(_save(fig, out / "fig7_intermediate.png", plt))

    # Fig. 8: dataset size growth
    fig, ax = plt.subplots(figsize=(5.2, 3.2))
    for s in STRATEGIES:
        curves = [_curve(r[s], "n_points") for r in per_seed]
        for cx, cy in curves:
            ax.plot(cx, cy, ".-", color=COLOURS[s], alpha=0.3, lw=0.8, ms=3)
        ax.plot(grid, _step_mean(curves, grid), "-", color=COLOURS[s], lw=2, label=LABELS[s],
                    drawstyle="steps-post")
    ax.set_xlabel("executions contributing to D")
    ax.set_ylabel("points in D")
    ax.set_title("Fig. 8: dataset size growth")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(_save(fig, out / "fig8_dataset_size.png", plt))
    return paths


def _save(fig: Any, path: Path, plt: Any) -> Path:
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- report
def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count()}


def _fmt(iv: dict[str, Any], scale: float = 1.0, digits: int = 2, unit: str = "") -> str:
    m = iv["mean"] * scale
    if iv["lo"] is None:
        return f"{m:.{digits}f}{unit}"
    return f"{m:.{digits}f}{unit} [{iv['lo'] * scale:.{digits}f}, {iv['hi'] * scale:.{digits}f}]"


def write_report(results: dict[str, Any], run: dict[str, Any], out: Path,
                 figures: Sequence[Path]) -> Path:
    """``report.md``: paper beside ours, the spread, the claims, per-seed numbers, the run."""
    s = results["summary"]
    pol = s["policies"]
    seeds = results["seeds"]
    lines = [
        "# A-OPI experiment on the emulated RMP: baseline, advised, hybrid, teleoperation",
        "",
        f"Seeds {', '.join(map(str, seeds))} ({len(seeds)}); means with a 95% t-interval over "
        "seeds in brackets. Success: e_xy < 1 m and e_theta < pi/2 on the "
        f"{results['config']['n_test_goals']} test goals. The paper reports one run of each "
        "policy on a real Segway RMP and gives errors only as bar charts (Fig. 6), so only "
        "its success rates and execution counts can be set beside ours.",
        "",
        "## Final policies",
        "",
        "| policy | success, paper | success, ours | e_xy (m), ours | e_theta (rad), ours "
        "| executions in D, paper | executions in D, ours | points in D, ours |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in POLICIES:
        e = pol[p]
        lines.append(
            f"| {LABELS[p]} | {100 * PAPER[p]['success']:.0f}% | {_fmt(e['success_rate'], 100, 0, '%')} "
            f"| {_fmt(e['mean_position_error_m'], 1, 3)} | {_fmt(e['mean_heading_error_rad'], 1, 3)} "
            f"| {PAPER[p]['executions']} | {_fmt(e['n_executions_in_D'], 1, 1)} "
            f"| {_fmt(e['n_points'], 1, 0)} |")
    lines += ["", "The final policy is the best evaluated one (the paper halted once test performance "
              "no longer improved), which favours lucky evaluations of 25 goals. The last evaluated "
              "policy of each strategy, with no selection:", "",
              "| policy | success | e_xy (m) | e_theta (rad) | executions in D | points in D |",
              "|---|---|---|---|---|---|"]
    for p in STRATEGIES:
        e = pol[p]
        lines.append(f"| {LABELS[p]} | {_fmt(e['last_success_rate'], 100, 0, '%')} "
                     f"| {_fmt(e['last_mean_position_error_m'], 1, 3)} "
                     f"| {_fmt(e['last_mean_heading_error_rad'], 1, 3)} "
                     f"| {_fmt(e['last_n_executions_in_D'], 1, 1)} | {_fmt(e['last_n_points'], 1, 0)} |")
    lines += ["", "Teacher effort up to the final policy (mean over seeds):", "",
              "| policy | practice runs (total) | operator applications | advised points "
              "| teleop demonstrations | teleop s |", "|---|---|---|---|---|---|"]
    for p in STRATEGIES:
        e = pol[p]
        lines.append(
            f"| {LABELS[p]} | {_fmt(e['practice_runs'], 1, 1)} | {_fmt(e['effort_operator_applications'], 1, 1)} "
            f"| {_fmt(e['effort_advised_points'], 1, 0)} | {_fmt(e['effort_teleop_demos'], 1, 1)} "
            f"| {_fmt(e['effort_teleop_s'], 1, 0)} |")
    lines += ["", "## The paper's qualitative claims, judged on paired differences over seeds", "",
              "\"Clearly\": the 95% interval of the paired difference excludes 0 in the claimed "
              "direction. \"Matches or beats\": the mean difference is on the claimed side, or the "
              "interval reaches it.", "", "| claim | holds | mean difference [95% CI] |", "|---|---|---|"]
    for c in s["claims"]:
        iv = {"mean": c["mean"], "lo": c["lo"], "hi": c["hi"]}
        lines.append(f"| {c['claim']} | {'yes' if c['holds'] else '**no**'} | {_fmt(iv, 1, 3)} |")
    lines += ["", "## Per seed (final policies)", "",
              "| seed | " + " | ".join(f"{LABELS[p]} success / e_xy / e_theta / points" for p in POLICIES) + " |",
              "|---|" + "---|" * len(POLICIES)]
    for i, seed in enumerate(seeds):
        cells = []
        for p in POLICIES:
            e = pol[p]
            cells.append(f"{100 * e['success_rate']['per_seed'][i]:.0f}% / "
                         f"{e['mean_position_error_m']['per_seed'][i]:.2f} / "
                         f"{e['mean_heading_error_rad']['per_seed'][i]:.2f} / "
                         f"{e['n_points']['per_seed'][i]:.0f}")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    lines += ["", "## Figures", ""]
    for f in figures:
        lines.append(f"![{f.stem}]({f.name})")
        lines.append("")
    cfg = results["config"]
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
        f"- jobs: {run.get('jobs')}, wall time: {run.get('wall_s', float('nan')):.0f} s",
        "- every number is in `results.json`; the datasets are in `seed*/`.",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _jsonable(x: Any) -> Any:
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


def write_outputs(per_seed: Sequence[dict[str, Any]], config: dict[str, Any], run: dict[str, Any],
                  out: Path, *, figures: bool = True) -> dict[str, Any]:
    """Write results.json, run.json, the figures and report.md into ``out``; the results."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    per_seed = sorted(per_seed, key=lambda r: r["seed"])
    results = _jsonable({"config": config, "seeds": [r["seed"] for r in per_seed],
                         "paper": PAPER, "summary": aggregate(per_seed), "per_seed": list(per_seed)})
    (out / "results.json").write_text(json.dumps(results, sort_keys=True, separators=(",", ":")) + "\n",
                                      encoding="utf-8")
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
    per_seed: dict[int, Any] = {}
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
    results["summary"] = _jsonable(aggregate(results["per_seed"]))  # this code's summary
    run = parts[0][1] if len(parts) == 1 else {
        "parts": [r for _, r in parts], "machine": parts[0][1].get("machine", {}),
        "jobs": parts[0][1].get("jobs"), "wall_s": float(sum(r.get("wall_s", 0.0) for _, r in parts)),
        "command": "\n".join(r.get("command", "") for _, r in parts)}
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "results.json").write_text(json.dumps(results, sort_keys=True, separators=(",", ":")) + "\n",
                                       encoding="utf-8")
    (dest / "run.json").write_text(json.dumps(run, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    figs = write_figures(results["summary"], results["per_seed"], dest)
    return write_report(results, run, dest, figs)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aopi_hw.experiment.report OUT [OUT...] [--to DEST]``: redraw figures and
    the report (several OUTs: merge batches of different seeds)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m aopi_hw.experiment.report", description=main.__doc__)
    p.add_argument("outs", nargs="+", type=Path, help="output directories of aopi experiment")
    p.add_argument("--to", type=Path, default=None, help="destination (default: the only OUT)")
    args = p.parse_args(argv)
    print(rewrite(args.outs, args.to))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
