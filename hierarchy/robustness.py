"""The robustness table over many keys (sweep_keys.py; docs/robustness.md): per method, every
run's mean and milestone rates, the mean of runs, the worst run, the runs that collapsed, and each
run paired on the same worlds with another method."""

from __future__ import annotations

from typing import Any

import numpy as np

from hierarchy.milestones import AGENT_GOALS
from hierarchy.stats import headline, mean_ci, runs_ci


def by_key(rows: list[dict[str, Any]], value: Any) -> dict[str, list[float]]:
    """``value(row)`` of each row, grouped by the row's key (for ``runs_ci``)."""
    grouped: dict[str, list[float]] = {}
    for row in rows:
        grouped.setdefault(row["key"], []).append(value(row))
    return grouped


def robustness(
    runs: list[dict[str, Any]],
    methods: list[str],
    paired_with: str = "SEIHAI",
    default_key: str = "default",
    samples: int = 2000,
) -> dict[str, Any]:
    """Per method of ``methods`` that has runs: every run's mean [CI], the mean of runs [CI], the
    worst run, how many runs collapsed (a mean under half the method's median run), per milestone
    on how many runs its rate is at least 80% of the default key's (mean over its seeds), and,
    paired on the same worlds, every run against ``paired_with`` where both were played (how many
    are below it: the paired interval under 0) and the mean difference over those runs [CI]."""
    table: dict[str, Any] = {}
    by = {(r["method"], r["key"], r["seed"]): r for r in runs}
    for method in [m for m in methods if any(r["method"] == m for r in runs)]:
        mine = [r for r in runs if r["method"] == method]
        means = np.array([r["scores"].mean() for r in mine])
        median = float(np.median(means))
        defaults = [r for r in mine if r["key"] == default_key]
        goals = list(AGENT_GOALS.values())
        default_rates = None
        if defaults:
            default_rates = {g: float(np.mean([r["rates"][g] for r in defaults])) for g in goals}
        rows = []
        for r, m in zip(mine, means):
            row = {
                "key": r["key"],
                "seed": r["seed"],
                "mean": float(m),
                "ci95": mean_ci(r["scores"]),
                "rates": r["rates"],
                "collapsed": bool(m < 0.5 * median),
                "agent_steps": r["agent_steps"],
                "choice": r["choice"],
            }
            other = by.get((paired_with, r["key"], r["seed"]))
            if other is not None and method != paired_with:
                diff = r["scores"] - other["scores"]
                row["paired"] = (float(diff.mean()), mean_ci(diff))
            rows.append(row)
        worst = rows[int(np.argmin(means))]
        paired = [row for row in rows if "paired" in row]
        differences = np.array([row["paired"][0] for row in paired])
        table[method] = {
            "headline": headline(mine, samples),
            "runs": rows,
            "mean_of_runs": float(means.mean()),
            "mean_of_runs_ci95": runs_ci(by_key(rows, lambda row: row["mean"]), samples),
            "worst": {"key": worst["key"], "seed": worst["seed"], "mean": worst["mean"]},
            "collapsed": int(sum(row["collapsed"] for row in rows)),
            "paired_with": paired_with,
            "paired_runs": len(paired),
            "below_paired": int(sum(row["paired"][1][1] < 0 for row in paired)),
            # the choice between two methods: their mean difference over the runs both played
            "paired_over_runs": {
                "mean": float(differences.mean()),
                "ci95": runs_ci(by_key(paired, lambda row: row["paired"][0]), samples),
                "up": int((differences > 0).sum()),
                "down": int((differences < 0).sum()),
                "same": int((differences == 0).sum()),
            }
            if paired
            else None,
            "default_rates": default_rates,
            "at_least_80_percent_of_default": {
                g: int(sum(row["rates"][g] >= 0.8 * default_rates[g] for row in rows))
                for g in goals
                if default_rates and default_rates[g] > 0
            },
        }
    return table


def busiest(agent_steps: dict[str, int]) -> str:
    """'  (most steps: <agent> <share>)' for a run's agent steps; empty without them."""
    if not agent_steps:
        return ""
    agent = max(agent_steps, key=agent_steps.get)
    return f"  (most steps: {agent} {100 * agent_steps[agent] / sum(agent_steps.values()):.0f}%)"


def kept(choice: dict[str, Any] | None) -> str:
    """'  (kept candidate <k>: <its mean> against <the others'>)' for a run's choice among its
    candidates on training worlds; empty for a hierarchy that chooses nothing. A near tie there
    is where a run's choice is a coin toss."""
    if not choice:
        return ""
    means, k = choice["mean_scores"], choice["chosen"]
    others = ", ".join(f"{m:.2f}" for i, m in enumerate(means) if i != k)
    return f"  (kept candidate {k}: {means[k]:.2f} against {others} on training worlds)"


def format_robustness(table: dict[str, Any]) -> str:
    goals = list(AGENT_GOALS.values())
    lines = []
    for method, t in table.items():
        lines.append(f"\n{method}:")
        lines.append(
            f"{'key':12s}{'seed':>5s}{'mean [95% CI]':>26s}"
            + "".join(f"{g[:12]:>13s}" for g in goals)
            + f"{'- ' + t['paired_with'] + ' [95% CI]':>40s}"
        )
        for row in t["runs"]:
            paired = row.get("paired")
            lines.append(
                f"{row['key']:12s}{row['seed']:5d}{row['mean']:9.2f} "
                f"[{row['ci95'][0]:7.2f}, {row['ci95'][1]:7.2f}]"
                + "".join(f"{100 * row['rates'][g]:12.1f}%" for g in goals)
                + (
                    f"{paired[0]:+22.2f} [{paired[1][0]:+7.2f}, {paired[1][1]:+7.2f}]"
                    if paired
                    else f"{'':40s}"
                )
                + ("  COLLAPSED" if row["collapsed"] else "")
                + busiest(row["agent_steps"])
                + kept(row["choice"])
            )
        low, high = t["mean_of_runs_ci95"]
        lines.append(
            f"{len(t['runs'])} runs, mean of runs {t['mean_of_runs']:.2f} [{low:.2f}, {high:.2f}] "
            f"(keys, then seeds resampled); worst "
            f"{t['worst']['key']} seed {t['worst']['seed']} ({t['worst']['mean']:.2f}); "
            f"{t['collapsed']} collapsed (mean under half the median run); "
            + (
                f"{t['below_paired']} of {t['paired_runs']} below {t['paired_with']} on the same "
                "worlds"
                if t["paired_runs"]
                else f"{t['paired_with']} not played on these runs"
            )
        )
        if t["paired_over_runs"]:
            p = t["paired_over_runs"]
            lines.append(
                f"paired with {t['paired_with']} over the {t['paired_runs']} runs both played: "
                f"{p['mean']:+.2f} [{p['ci95'][0]:+.2f}, {p['ci95'][1]:+.2f}] (keys, then seeds "
                f"resampled); {p['up']} runs up, {p['down']} down, {p['same']} the same"
            )
        h = t["headline"]
        lines.append(
            f"over all runs: mean {h['mean']:.2f} [{h['ci95'][0]:.2f}, {h['ci95'][1]:.2f}] (keys, "
            f"seeds and episodes resampled), IQM {h['iqm']:.2f}; worst key {h['worst_key']['key']} "
            f"({h['worst_key']['mean']:.2f} over its seeds), worst training seed "
            f"{h['worst_seed']['seed']} ({h['worst_seed']['mean']:.2f} over the keys); "
            + ", ".join(f"{g} {100 * r:.1f}%" for g, r in h["rates"].items())
        )
        if t["at_least_80_percent_of_default"]:
            lines.append(
                "runs with a rate at least 80% of the default key's: "
                + ", ".join(
                    f"{g} {n}/{len(t['runs'])}"
                    for g, n in t["at_least_80_percent_of_default"].items()
                )
            )
    return "\n".join(lines)
