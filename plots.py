"""Plots of what the scripts wrote: learning curves, Table 3 as a funnel against the paper's, the
score distribution, and the multi-seed comparison with its intervals, as PNGs (matplotlib:
requirements-viz.txt).

Each path is a run directory (every ``metrics.jsonl`` under it, written by the scripts while they
run: one learning-curve PNG per run) or a JSON file of ``run_hierarchy.py --json`` (its ``per_seed``
evaluations and their ``summary``): Table 3 as a funnel of SEIHAI's phase rates beside the paper's
(over every seed: the mean, the seeds' range as whiskers), every method's score distribution beside
the paper's, and each method's mean and IQM score with their 95% intervals and the seeds' means.

    python plots.py runs/artifacts_quick --out plots          # learning curves of every component
    python plots.py seeds.json --out plots
        # table3_funnel, score_distribution, seed_comparison
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

import seihai
from mineworld import cli
from mineworld.data import atomic_write

# The paper's Table 3 (seihai.tex, tab:AgentEvaluation; 200 episodes): each agent's conditional rate
# and rate, and the episodes ending at each milestone (scores 0, 1, 3, 7, 11, 19, 35, 67, 99, 163,
# 291, 547, 1571).
PAPER_RATES = {
    "ChopTree": (0.640, 0.640),
    "CraftWoodenPickaxe": (0.786, 0.460),
    "DigStone": (0.783, 0.360),
    "CraftStonePickaxe": (0.847, 0.315),
    "RandomSearch": (0.230, 0.070),
}
PAPER_EPISODES = {0: 72, 1: 11, 3: 15, 7: 3, 11: 6, 19: 20, 35: 9, 67: 2, 99: 47, 163: 14}
PAPER_MEAN_SCORE = 39.55
CURVE_COLUMNS = 3
SMOOTH_ABOVE = 60  # curves with more points get a running mean over the raw points


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    parser.add_argument(
        "paths",
        nargs="+",
        type=Path,
        help="run directories (searched for metrics.jsonl) and run_hierarchy.py --json files",
    )
    parser.add_argument(
        "--out", type=cli.output_dir, default="plots", help="directory the PNGs are written to"
    )
    parser.add_argument(
        "--method",
        type=str,
        default="SEIHAI",
        help="the method whose Table 3 the funnel shows (a key of the run_hierarchy.py JSON)",
    )
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.out = Path(args.out)
    return args


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise ModuleNotFoundError(
            "plots need matplotlib: pip install -r requirements-viz.txt"
        ) from None
    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    _pyplot().close(fig)
    return path


# ---------------------------------------------------------------------------------- learning curves
def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of each value and the ``window - 1`` before it (fewer at the start)."""
    sums = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(1, len(values) + 1)
    start = np.maximum(0, index - window)
    return (sums[index] - sums[start]) / (index - start)


def plot_learning_curves(metrics_path: Path, name: str, out: Path) -> Path | None:
    """One panel per tag of the last run in ``metrics_path`` logged at two steps or more
    (evaluations and codebook sizes, logged once, are no curve), over global_step; None if the run
    logged no curve."""
    curves = {
        tag: points
        for tag, points in seihai.read_metrics(metrics_path).items()
        if len(np.unique(points[0])) > 1
    }
    if not curves:
        return None
    plt = _pyplot()
    columns = min(CURVE_COLUMNS, len(curves))
    rows = -(-len(curves) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 2.8 * rows), squeeze=False)
    for ax, (tag, (steps, values)) in zip(axes.flat, sorted(curves.items())):
        if len(values) > SMOOTH_ABOVE:
            ax.plot(steps, values, ".", markersize=2, alpha=0.25, color="tab:blue")
            ax.plot(steps, running_mean(values, len(values) // 20), color="tab:blue", linewidth=1.5)
        else:
            ax.plot(
                steps, values, "o-" if len(values) < 20 else "-", markersize=3, color="tab:blue"
            )
        ax.set_title(tag, fontsize=10)
        ax.set_xlabel("global_step", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(curves) :]:
        ax.set_visible(False)
    fig.suptitle(name, fontsize=11)
    fig.tight_layout()
    return _save(fig, out / f"curves_{name.replace('/', '_')}.png")


# ---------------------------------------------------------------------------------- evaluations
def load_evaluations(path: Path) -> tuple[dict[str, list[dict[str, Any]]], dict[str, Any]]:
    """(method -> its evaluations, one per training seed; the summary) of a run_hierarchy.py --json
    file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read it as JSON ({err})") from None
    if not isinstance(data, dict) or "per_seed" not in data or "summary" not in data:
        raise ValueError(
            f"{path}: not a run_hierarchy.py --json file (it has no 'per_seed' and 'summary')"
        )
    evaluations: dict[str, list[dict[str, Any]]] = {}
    for seed in sorted(data["per_seed"], key=int):
        for method, result in data["per_seed"][seed].items():
            evaluations.setdefault(method, []).append(result)
    return evaluations, data["summary"]


def plot_funnel(evaluations: list[dict[str, Any]], method: str, out: Path) -> Path:
    """Table 3 as a funnel: each agent's rate (the share of episodes reaching its goal item) as a
    centred bar, the mean over seeds with the seeds' range as whiskers, beside the paper's rate
    (dashed outline), with the conditional rates written beside."""
    plt = _pyplot()
    agents = [a["agent"] for a in evaluations[0]["agents"]]
    goals = [a["goal"] for a in evaluations[0]["agents"]]
    rates = np.array([[a["rate"] for a in e["agents"]] for e in evaluations])  # (seeds, agents)
    conditional = np.array([[a["conditional_rate"] for a in e["agents"]] for e in evaluations])
    mean = rates.mean(axis=0)
    y = np.arange(len(agents))[::-1]
    fig, ax = plt.subplots(figsize=(8.5, 0.55 * len(agents) + 0.85))
    ax.barh(
        y,
        mean,
        left=(1 - mean) / 2,
        height=0.6,
        color="tab:green",
        alpha=0.8,
        label=f"{method} (this run)",
    )
    # the agents past the paper have no paper bar
    in_paper = np.array([a in PAPER_RATES for a in agents])
    paper = np.array([PAPER_RATES[a][1] if a in PAPER_RATES else np.nan for a in agents])
    ax.barh(
        y[in_paper],
        paper[in_paper],
        left=(1 - paper[in_paper]) / 2,
        height=0.6,
        fill=False,
        edgecolor="black",
        linestyle="--",
        label="paper (Table 3)",
    )
    if len(evaluations) > 1:
        low, high = rates.min(axis=0), rates.max(axis=0)
        ax.errorbar(
            0.5 + mean / 2,
            y,
            xerr=[(mean - low) / 2, (high - mean) / 2],
            fmt="none",
            ecolor="black",
            capsize=3,
            linewidth=1,
        )
    for yi, agent, r, c, p in zip(y, agents, mean, _mean_or_nan(conditional), paper):
        ax.text(
            1.02,
            yi,
            f"{r:.1%}, cond. {_percent(c)}\n"
            + (
                f"paper {p:.1%}, cond. {PAPER_RATES[agent][0]:.1%}"
                if agent in PAPER_RATES
                else "past the paper"
            ),
            va="center",
            fontsize=8,
        )
    ax.set_yticks(y, [f"{a}\n({g})" for a, g in zip(agents, goals)], fontsize=8)
    ax.set_xlim(0, 1)
    ax.set_xticks([])
    seeds = f", {len(evaluations)} seeds" if len(evaluations) > 1 else ""
    fig.suptitle(
        f"Table 3 funnel: share of {evaluations[0]['episodes']} episodes reaching each agent's "
        f"goal{seeds}",
        fontsize=10,
    )
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, fontsize=8, frameon=False)
    for side in ("top", "right", "bottom"):
        ax.spines[side].set_visible(False)
    fig.tight_layout()
    fig.subplots_adjust(right=0.7)
    return _save(fig, out / "table3_funnel.png")


def _mean_or_nan(values: np.ndarray) -> np.ndarray:
    """Column means ignoring NaN (a conditional rate after a zero rate), NaN where a column has no
    number."""
    counts = (~np.isnan(values)).sum(axis=0)
    return np.where(counts > 0, np.nansum(values, axis=0) / np.maximum(counts, 1), np.nan)


def _percent(x: float) -> str:
    return "-" if np.isnan(x) else f"{x:.1%}"


def plot_score_distribution(evaluations: dict[str, list[dict[str, Any]]], out: Path) -> Path:
    """Share of episodes ending at each score, per method (every seed's episodes pooled) and the
    paper's."""
    plt = _pyplot()
    shares = {}
    for method, results in evaluations.items():
        scores = np.concatenate([np.asarray(r["scores"], dtype=np.int64) for r in results])
        values, counts = np.unique(scores, return_counts=True)
        shares[f"{method} (mean {scores.mean():.2f})"] = dict(
            zip(values.tolist(), (counts / len(scores)).tolist())
        )
    total = sum(PAPER_EPISODES.values())
    shares[f"paper SEIHAI (mean {PAPER_MEAN_SCORE})"] = {
        s: n / total for s, n in PAPER_EPISODES.items()
    }
    scores = sorted(set().union(*shares.values()))
    width = 0.8 / len(shares)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(scores) * len(shares) ** 0.5 + 2), 3.4))
    for i, (label, share) in enumerate(shares.items()):
        ax.bar(
            np.arange(len(scores)) + (i - (len(shares) - 1) / 2) * width,
            [share.get(s, 0.0) for s in scores],
            width=width,
            label=label,
            hatch="//" if label.startswith("paper") else None,
            fill=not label.startswith("paper"),
            edgecolor="black" if label.startswith("paper") else None,
        )
    ax.set_xticks(np.arange(len(scores)), [str(s) for s in scores], fontsize=8)
    ax.set_xlabel(
        "episode score (the furthest milestone's: 0 none, 1 log, ..., 19 wooden pickaxe, "
        "35 cobblestone, 67/99 stone tools, 163 iron ore)",
        fontsize=7,
    )
    ax.set_ylabel("share of episodes", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.legend(fontsize=7, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, out / "score_distribution.png")


def plot_seed_comparison(summary: dict[str, dict[str, Any]], out: Path) -> Path:
    """Each method's mean score and IQM over seeds as bars with their 95% intervals as whiskers, and
    every seed's mean score as a dot."""
    plt = _pyplot()
    methods = list(summary)
    x = np.arange(len(methods))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, (key, interval, label) in zip(
        axes, (("mean", "ci95", "mean score"), ("iqm", "iqm_ci95", "IQM score"))
    ):
        centre = np.array([summary[m][key] for m in methods], dtype=np.float64)
        bounds = np.array([summary[m][interval] for m in methods], dtype=np.float64)
        ax.bar(x, centre, color="tab:blue", alpha=0.7)
        for xi, value, top in zip(x, centre, bounds[:, 1]):
            ax.text(xi, top, f"{value:.2f}", ha="center", va="bottom", fontsize=8)
        ax.errorbar(
            x,
            centre,
            yerr=[centre - bounds[:, 0], bounds[:, 1] - centre],
            fmt="none",
            ecolor="black",
            capsize=4,
        )
        for xi, m in zip(x, methods):
            seeds = summary[m].get("seed_means", [])
            ax.plot(
                np.full(len(seeds), xi) + np.linspace(-0.15, 0.15, len(seeds)),
                seeds,
                "o",
                color="black",
                markersize=3,
            )
        ax.set_xticks(x, methods, fontsize=8)
        ax.set_title(f"{label}, 95% interval, seeds as dots", fontsize=10)
        ax.tick_params(labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, out / "seed_comparison.png")


# ---------------------------------------------------------------------------------- main
def run_name(metrics_path: Path, root: Path) -> str:
    """The run's name: its directory relative to ``runs/`` where it is under one, else to
    ``root``."""
    parts = metrics_path.parent.resolve().parts
    if "runs" in parts:
        return (
            "/".join(parts[len(parts) - 1 - parts[::-1].index("runs") + 1 :])
            or metrics_path.parent.name
        )
    return str(metrics_path.parent.relative_to(root)) if metrics_path.parent != root else root.name


def main(args: argparse.Namespace) -> list[Path]:
    written: list[Path] = []
    for path in args.paths:
        if not path.exists():
            raise FileNotFoundError(f"{path} not found")
        if path.is_dir():
            runs = sorted(path.rglob(seihai.METRICS_FILE))
            if not runs:
                raise FileNotFoundError(f"{path}: no {seihai.METRICS_FILE} under it")
            for metrics_path in runs:
                written.append(
                    plot_learning_curves(metrics_path, run_name(metrics_path, path), args.out)
                )
            continue
        evaluations, summary = load_evaluations(path)
        if args.method not in evaluations:
            raise ValueError(
                f"{path}: no method {args.method!r} (--method); it has {sorted(evaluations)}"
            )
        written.append(plot_funnel(evaluations[args.method], args.method, args.out))
        written.append(plot_score_distribution(evaluations, args.out))
        written.append(plot_seed_comparison(summary, args.out))
    written = [p for p in written if p is not None]
    for p in written:
        print(f"wrote {p}")
    return written


if __name__ == "__main__":
    cli.run(main, parse_args())
