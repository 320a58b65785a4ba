"""The score distribution: over training seeds, per method the mean over seeds and the interquartile
mean over all episodes (rliable's IQM), each with a two-level 95% bootstrap interval; over keys, a
run's interval, the report's headline and the intervals over runs that the robustness table
chooses on."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.stats

from hierarchy.components import METHODS
from hierarchy.milestones import AGENT_GOALS, goal_rate, percent


def interquartile_mean(scores: np.ndarray, axis: int | None = None) -> Any:
    """The mean of the middle half of the scores (rliable's IQM: a quarter trimmed from each end):
    of all of them, or of each slice along ``axis`` (an array of them)."""
    iqm = scipy.stats.trim_mean(np.asarray(scores, dtype=np.float64), 0.25, axis=axis)
    return float(iqm) if axis is None else iqm


def bootstrap_ci(
    groups: list[Any],
    statistic: Any,
    samples: int,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """95% percentile interval of ``statistic`` (of the pooled episode scores) under a bootstrap
    that resamples every level of ``groups`` in turn: a list of per-seed score arrays resamples the
    training seeds, then each drawn seed's episodes, so the interval holds both the seed-to-seed
    and the world-to-world variation (scipy.stats.bootstrap resamples one level only); a list of
    such lists (keys, each its seeds) resamples the keys first. ``statistic`` takes NumPy's
    ``axis`` (np.mean, interquartile_mean): where every resample has the same size, one call
    scores them all, one per row."""
    resamples = []
    for _ in range(samples):
        drawn = [groups[i] for i in rng.integers(len(groups), size=len(groups))]
        while not isinstance(drawn[0], np.ndarray):  # one level down, each group in turn
            drawn = [group[i] for group in drawn for i in rng.integers(len(group), size=len(group))]
        resamples.append(np.concatenate([x[rng.integers(len(x), size=len(x))] for x in drawn]))
    if len({len(r) for r in resamples}) == 1:
        values = statistic(np.stack(resamples), axis=1)
    else:
        values = np.array([statistic(r) for r in resamples])
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def mean_ci(scores: np.ndarray, samples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean over one run's episodes."""
    if np.ptp(scores) == 0:  # every episode alike: nothing to resample
        return float(scores[0]), float(scores[0])
    interval = scipy.stats.bootstrap(
        (scores,), np.mean, n_resamples=samples, method="percentile", rng=seed
    ).confidence_interval
    return float(interval.low), float(interval.high)


def headline(runs: list[dict[str, Any]], samples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The report's figure over one method's runs: the mean over every run's episodes with a 95%
    three-level percentile bootstrap (resample the keys, then each drawn key's training seeds, then
    each drawn run's episodes, so the interval holds the key-to-key, the seed-to-seed and the
    world-to-world variation), the IQM over all episodes, the mean rate of each milestone over the
    runs, the worst key (the mean over its seeds) and the worst training seed (the mean over the
    keys)."""
    keys = sorted({r["key"] for r in runs})
    seeds = sorted({r["seed"] for r in runs})
    by_key = {k: [r["scores"] for r in runs if r["key"] == k] for k in keys}
    low, high = bootstrap_ci(
        [by_key[k] for k in keys], np.mean, samples, np.random.default_rng(seed)
    )
    key_means = {k: float(np.mean([x.mean() for x in by_key[k]])) for k in keys}
    seed_means = {
        s: float(np.mean([r["scores"].mean() for r in runs if r["seed"] == s])) for s in seeds
    }
    worst_key, worst_seed = min(key_means, key=key_means.get), min(seed_means, key=seed_means.get)
    pooled = np.concatenate([r["scores"] for r in runs])
    return {
        "mean": float(pooled.mean()),
        "ci95": (float(low), float(high)),
        "iqm": interquartile_mean(pooled),
        "rates": {g: float(np.mean([r["rates"][g] for r in runs])) for g in runs[0]["rates"]},
        "key_means": key_means,
        "seed_means": {str(s): m for s, m in seed_means.items()},
        "worst_key": {"key": worst_key, "mean": key_means[worst_key]},
        "worst_seed": {"seed": worst_seed, "mean": seed_means[worst_seed]},
    }


def runs_ci(
    values: dict[str, list[float]], samples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """95% interval of the mean over runs of one value per run (a run's mean, or its mean
    difference from another method on the same worlds), ``values`` holding each key's runs: a
    two-level percentile bootstrap that resamples the keys, then each drawn key's training seeds,
    so a key with two seeds does not count as two independent keys."""
    groups = [[np.array([v]) for v in runs] for runs in values.values()]
    return bootstrap_ci(groups, np.mean, samples, np.random.default_rng(seed))


def summarize(per_seed: dict[int, dict[str, Any]], samples: int, seed: int = 0) -> dict[str, Any]:
    """Per method: each seed's mean score, the mean over seeds and the IQM over all episodes, each
    with a 95% bootstrap interval, and the mean over seeds of each agent's rate."""
    rng = np.random.default_rng(seed)
    summary = {}
    methods = [m for m in METHODS if all(m in results for results in per_seed.values())]
    for method in methods:
        scores = [
            np.asarray(results[method]["scores"], dtype=np.float64) for results in per_seed.values()
        ]
        rates = {
            goal: float(
                np.mean(
                    [
                        goal_rate(results[method]["milestones"], goal)
                        for results in per_seed.values()
                    ]
                )
            )
            for goal in AGENT_GOALS.values()
        }
        summary[method] = {
            "seed_means": [float(s.mean()) for s in scores],
            "mean": float(np.mean([s.mean() for s in scores])),
            "ci95": bootstrap_ci(scores, np.mean, samples, rng),
            "iqm": interquartile_mean(np.concatenate(scores)),
            "iqm_ci95": bootstrap_ci(scores, interquartile_mean, samples, rng),
            "rates": rates,
            "episodes": int(sum(len(s) for s in scores)),
            "env_frames": int(
                np.mean([results[method]["env_frames"]["total"] for results in per_seed.values()])
            ),
        }
    return summary


def format_summary(summary: dict[str, Any], seeds: list[int]) -> str:
    goals = list(AGENT_GOALS.values())
    lines = [
        f"{'Method':15s}{'Mean score [95% CI]':>26s}{'IQM [95% CI]':>24s}"
        + "".join(f"{g:>15s}" for g in goals)
        + f"{'Train frames':>14s}"
    ]
    for method, s in summary.items():
        lines.append(
            f"{method:15s}{s['mean']:9.2f} [{s['ci95'][0]:7.2f}, {s['ci95'][1]:7.2f}]"
            f"{s['iqm']:8.2f} [{s['iqm_ci95'][0]:6.2f}, {s['iqm_ci95'][1]:6.2f}]"
            + "".join(f"{percent(s['rates'][g]):>15s}" for g in goals)
            + f"{s['env_frames']:14d}"
        )
    lines.append(
        f"{len(seeds)} training seed(s) {seeds}, "
        f"{summary[next(iter(summary))]['episodes'] // len(seeds)} episodes each; rates are means "
        "over seeds"
    )
    return "\n".join(lines)
