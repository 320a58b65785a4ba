"""Action Discretization (SEIHAI paper, Method: "Action Discretization"), the shared action
codebooks.

The obfuscated action space is a 64-d box, so every agent acts through a finite set of centroids:

* ChopTree, DigStone and RandomSearch: their demo actions (ObtainDiamond phases 0, 2, 4, plus the
  Treechop demos) are split by whether the observation vector changes between t and t+1 (moving vs
  chopping and digging) and each set is K-means clustered into 30, giving 60 discrete actions;
* CraftWoodenPickaxe and CraftStonePickaxe: only the inventory-changing actions of each phase,
  clustered with a Dirichlet-process Gaussian mixture, so the number of crafting actions is found
  rather than fixed.

The phases come from the demos' rewards (seihai.division_points) with the log and stone thresholds
learned here as the demos' minimums and saved with the codebooks, so every other script divides the
demos the same way.

    python discretize.py --data-dir data
        # -> artifacts/codebooks.npz, runs/<run_name>/discretize.json
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans
from sklearn.mixture import BayesianGaussianMixture

import mineworld.data
import seihai
from mineworld import cli


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "discretize",
        seihai.DEFAULT_CODEBOOKS,
        seeds="K-means, the mixtures and subsampling",
        out_help="where to write the codebooks",
        codebooks=False,
    )
    parser.add_argument(
        "--n-clusters",
        type=cli.positive_int,
        default=30,
        help="K-means clusters per set (moving / inventory-changing): the paper's 30, 60 in all",
    )
    parser.add_argument(
        "--kmeans-n-init",
        type=cli.positive_int,
        default=4,
        help="K-means restarts (best inertia kept)",
    )
    parser.add_argument(
        "--max-kmeans-samples",
        type=cli.nonnegative_int,
        default=100_000,
        help="subsample each K-means set to at most this many actions (speed; 0 = all)",
    )
    parser.add_argument(
        "--treechop",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="add the Treechop demos' actions to the ChopTree/DigStone/RandomSearch sets (the "
        "ChopTree agent is first trained on Treechop, so its actions must be covered)",
    )
    parser.add_argument(
        "--dp-max-components",
        type=cli.positive_int,
        default=20,
        help="truncation level of the Dirichlet-process mixture (an upper bound, not the count)",
    )
    parser.add_argument(
        "--dp-concentration",
        type=cli.positive_float,
        default=0.01,
        help="Dirichlet-process concentration: smaller prefers fewer crafting actions",
    )
    parser.add_argument(
        "--dp-min-share",
        type=cli.fraction,
        default=0.03,
        help="a mixture component counts as a crafting action if it holds at least this share "
        "of the phase's inventory-changing actions (rarer ones are demonstrators' misclicks, "
        "e.g. a stone axe, which a uniform CraftStonePickaxe policy would waste stone on)",
    )
    parser.add_argument(
        "--dp-n-init",
        type=cli.positive_int,
        default=3,
        help="mixture restarts (best lower bound kept)",
    )
    parser.add_argument(
        "--decode-diagnostic",
        action="store_true",
        help="DIAGNOSTIC ONLY: decode the crafting centroids with the world's decoder to show what "
        "they mean (nothing else in SEIHAI may decode the obfuscation)",
    )
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("discretize", args.seed)
    return args


def subsample(actions: np.ndarray, limit: int, rng: np.random.Generator) -> np.ndarray:
    if limit <= 0 or len(actions) <= limit:
        return actions
    return actions[np.sort(rng.choice(len(actions), limit, replace=False))]


def kmeans_centroids(actions: np.ndarray, n_clusters: int, n_init: int, seed: int) -> np.ndarray:
    """(n_clusters, 64) K-means centroids, ordered by cluster size (largest first) so indices are
    stable."""
    if len(actions) < n_clusters:
        raise ValueError(
            f"{len(actions)} actions are too few for {n_clusters} clusters; use more demos or a "
            "smaller --n-clusters"
        )
    model = KMeans(n_clusters=n_clusters, n_init=n_init, random_state=seed).fit(actions)
    order = np.argsort(-np.bincount(model.labels_, minlength=n_clusters), kind="stable")
    return model.cluster_centers_[order].astype(np.float32)


def dirichlet_process_centroids(
    actions: np.ndarray, args: argparse.Namespace
) -> tuple[np.ndarray, np.ndarray]:
    """Centroids and sizes of the Dirichlet-process mixture's components that hold at least
    ``dp_min_share`` of the actions (the rest are the truncation's unused components), largest
    first."""
    if len(actions) < 2:
        raise ValueError(
            f"{len(actions)} inventory-changing crafting actions are too few to cluster"
        )
    mixture = BayesianGaussianMixture(
        n_components=min(args.dp_max_components, len(actions)),
        covariance_type="diag",
        weight_concentration_prior_type="dirichlet_process",
        weight_concentration_prior=args.dp_concentration,
        n_init=args.dp_n_init,
        max_iter=500,
        random_state=args.seed,
    ).fit(actions)
    sizes = np.bincount(mixture.predict(actions), minlength=mixture.n_components)
    keep = np.flatnonzero(sizes >= max(1, args.dp_min_share * len(actions)))
    keep = keep[np.argsort(-sizes[keep], kind="stable")]
    return mixture.means_[keep].astype(np.float32), sizes[keep]


def quantization_error(actions: np.ndarray, centroids: np.ndarray) -> float:
    """Mean distance from each action to its nearest centroid: how much the discretization loses."""
    if len(actions) == 0:
        return float("nan")
    nearest = np.concatenate(
        [
            ((chunk[:, None, :] - centroids[None]) ** 2).sum(-1).min(axis=1)
            for chunk in np.array_split(actions, max(1, len(actions) // 4096))
        ]
    )
    return float(np.sqrt(nearest).mean())


def treechop_actions(
    data_dir: str, obf_key: int | None
) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(actions, changed, fingerprint) of the Treechop demos, or None where the dataset has no
    Treechop directory (a damaged one is an error, not a reason to leave them out)."""
    if not os.path.isdir(os.path.join(data_dir, seihai.TREECHOP)):
        print(f"no Treechop demos used (no {seihai.TREECHOP} under {data_dir})")
        return None
    pipe = mineworld.data.make(seihai.TREECHOP, data_dir=data_dir)
    pipe.check_env_kwargs(obf_key=obf_key)
    tr = pipe.transitions()
    return (
        tr["action_vector"],
        seihai.inventory_changed(tr["obs_vector"], tr["next_obs_vector"]),
        pipe.fingerprint(),
    )


def train(args: argparse.Namespace) -> seihai.Codebooks:
    """Learn the thresholds, divide the demos, cluster, and save the codebooks."""
    start = time.time()
    seihai.seed_everything(args.seed)
    rng = np.random.default_rng(args.seed)
    demos = seihai.load_demos(args.data_dir)
    obf_key = demos.env_kwargs.get("obf_key")
    thresholds = seihai.learn_thresholds(list(zip(demos.dense_rewards, demos.sparse_rewards)))
    print(
        f"{len(demos.names)} ObtainDiamond demos; learned log threshold {thresholds.log_threshold} "
        f"(from {thresholds.log_support} demos), stone threshold {thresholds.stone_threshold} "
        f"(from {thresholds.stone_support}); source: {thresholds.source}; iron threshold "
        f"{thresholds.iron_threshold} (from {thresholds.iron_support})"
    )
    data = seihai.phased_transitions(demos, thresholds.log_threshold, thresholds.stone_threshold)
    counts = np.bincount(data.phase, minlength=len(seihai.PAPER_PHASES))
    print(
        "transitions per phase: "
        + ", ".join(f"{p} {n}" for p, n in zip(seihai.PAPER_PHASES, counts))
    )

    # ChopTree / DigStone / RandomSearch actions, split by inventory change.
    navigation = np.isin(data.phase, [seihai.CHOP_TREE, seihai.DIG_STONE, seihai.RANDOM_SEARCH])
    actions, changed = data.action_vector[navigation], data.changed[navigation]
    treechop = treechop_actions(args.data_dir, obf_key) if args.treechop else None
    if treechop is not None:
        actions, changed = (
            np.concatenate([actions, treechop[0]]),
            np.concatenate([changed, treechop[1]]),
        )
        print(f"+ {len(treechop[0])} Treechop transitions")
    sets = {"moving": actions[~changed], "inventory_changing": actions[changed]}
    centroids = []
    for name, set_actions in sets.items():
        print(f"K-means on {len(set_actions)} {name} actions into {args.n_clusters} clusters ...")
        centroids.append(
            kmeans_centroids(
                subsample(set_actions, args.max_kmeans_samples, rng),
                args.n_clusters,
                args.kmeans_n_init,
                args.seed,
            )
        )
    discrete = np.concatenate(centroids)

    # Crafting phases: inventory-changing actions only, Dirichlet-process mixture.
    crafting, sizes = {}, {}
    for key, phase in (
        ("craft_wooden_actions", seihai.CRAFT_WOODEN),
        ("craft_stone_actions", seihai.CRAFT_STONE),
    ):
        phase_actions = data.action_vector[(data.phase == phase) & data.changed]
        crafting[key], sizes[key] = dirichlet_process_centroids(phase_actions, args)
        print(
            f"{seihai.PHASES[phase]}: {len(phase_actions)} inventory-changing actions -> "
            f"{len(crafting[key])} crafting actions found (sizes {sizes[key].tolist()})"
        )

    errors = {
        name: quantization_error(subsample(a, 20_000, rng), c)
        for (name, a), c in zip(sets.items(), centroids)
    }
    meta = {
        "script": "discretize.py",
        "flags": vars(args),
        "seed": args.seed,
        "obf_key": obf_key,
        "texture_key": demos.env_kwargs.get("texture_key"),
        "env_kwargs": demos.env_kwargs,
        "data_fingerprint": demos.fingerprint,
        "treechop_fingerprint": treechop[2] if treechop else None,
        "log_threshold": thresholds.log_threshold,
        "stone_threshold": thresholds.stone_threshold,
        "threshold_support": [thresholds.log_support, thresholds.stone_support],
        "threshold_source": thresholds.source,
        "iron_threshold": thresholds.iron_threshold,
        "iron_threshold_support": thresholds.iron_support,
        "n_moving": args.n_clusters,
        "sizes": {"discrete_actions": len(discrete), **{k: len(v) for k, v in crafting.items()}},
        "set_sizes": {name: len(a) for name, a in sets.items()},
        "crafting_cluster_sizes": {k: v.tolist() for k, v in sizes.items()},
        "phase_transitions": dict(zip(seihai.PAPER_PHASES, counts.tolist())),
    }
    codebooks = seihai.save_codebooks(args.out, {"discrete_actions": discrete, **crafting}, meta)
    metrics = {
        **{
            k: meta[k]
            for k in (
                "log_threshold",
                "stone_threshold",
                "threshold_support",
                "threshold_source",
                "iron_threshold",
                "iron_threshold_support",
                "sizes",
                "set_sizes",
                "crafting_cluster_sizes",
                "phase_transitions",
            )
        },
        "quantization_error": errors,
        "codebook_fingerprint": codebooks.fingerprint,
        "wall_seconds": time.time() - start,
    }
    seihai.write_json(Path("runs") / args.run_name / "discretize.json", metrics)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))
    for name, error in errors.items():
        writer.add_scalar(f"codebooks/quantization_error_{name}", error, 0)
    for key in ("log_threshold", "stone_threshold"):
        writer.add_scalar(f"codebooks/{key}", meta[key], 0)
    for key, size in meta["sizes"].items():
        writer.add_scalar(f"codebooks/n_{key}", size, 0)
    writer.close()
    print(
        f"codebooks: {len(discrete)} discrete actions, {len(crafting['craft_wooden_actions'])} "
        f"CraftWoodenPickaxe and {len(crafting['craft_stone_actions'])} CraftStonePickaxe actions "
        f"-> {args.out} (fingerprint {codebooks.fingerprint}); {metrics['wall_seconds']:.1f}s"
    )
    if args.decode_diagnostic:
        decode_diagnostic(codebooks)
    return codebooks


def decode_diagnostic(codebooks: seihai.Codebooks) -> None:
    """Print what the crafting centroids do, decoded with the world's decoder (a diagnostic for
    people only)."""
    from mineworld import items
    from mineworld.obfuscation import Obfuscator

    decoder = Obfuscator(codebooks.meta["obf_key"])
    for key in ("craft_wooden_actions", "craft_stone_actions"):
        raw = decoder.decode_action(getattr(codebooks, key))
        print(f"[diagnostic] {key}:")
        for i in range(len(raw.keys)):
            keys = [k for k, on in zip(items.KEYS, raw.keys[i]) if on]
            enums = {
                name: values[getattr(raw, name)[i]]
                for name, values in items.ENUMS.items()
                if getattr(raw, name)[i] > 0
            }
            print(f"  {i:2d}: keys={keys} camera={raw.camera[i].round(1).tolist()} {enums}")


if __name__ == "__main__":
    cli.run(train, parse_args())
