"""Calibration of ObtainDiamond against a uniformly random policy: the world's difficulty contract.

    python -m mineworld.calibrate [--episodes 200] [--seed 0] [--json]

Plays ``--episodes`` full ObtainDiamond episodes with action vectors drawn uniformly from the
VectorObf box, in ``make_vec`` worlds, and reports the mean score (sparse reward) with its standard
error, the max score and, per item, the share of episodes in which it was ever held. The contract,
which a world change must keep: the mean score is at most 5 and no episode makes a wooden pickaxe
(so everything past the first crafts needs a purposeful agent). Exits with status 1 if the contract
fails.
"""

from __future__ import annotations

import argparse
import json
import sys

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode

import mineworld  # noqa: F401 - registers the ids
from mineworld import cli
from mineworld import items as T
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW

ENV_ID = "mineworld/ObtainDiamondVectorObf-v0"
MAX_MEAN_SCORE = 5.0
REPORTED_ITEMS = tuple(T.REWARD_VALUES) + tuple(
    i for i in T.INVENTORY_ITEMS if i not in T.REWARD_VALUES
)


def random_episodes(episodes: int, seed: int, num_envs: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Scores (E,) and ever-held flags (E, N_ITEMS) of ``episodes`` random-policy episodes.

    Env i contributes exactly its first ``quota[i]`` episodes: keeping whichever episodes finish
    first would over-sample short (lava) episodes.
    """
    num_envs = min(num_envs, episodes)
    quota = np.full(num_envs, episodes // num_envs) + (np.arange(num_envs) < episodes % num_envs)
    envs = gymnasium.make_vec(
        ENV_ID, num_envs=num_envs, info_state=True, autoreset_mode=AutoresetMode.SAME_STEP
    )
    rng = np.random.default_rng(seed)
    _, info = envs.reset(seed=seed)
    score = np.zeros(num_envs)
    held = _held(info)
    done_count = np.zeros(num_envs, dtype=np.int64)
    scores, helds = [], []
    while (done_count < quota).any():
        vectors = rng.uniform(ACTION_LOW, ACTION_HIGH, (num_envs, 64)).astype(np.float32)
        _, reward, terminated, truncated, info = envs.step({"vector": vectors})
        score += reward
        ended = terminated | truncated
        # ended rows: their new episode's start; their last state is in final_info
        now = _held(info)
        if ended.any():
            held |= np.where(ended[:, None], _held(info["final_info"]), now)
        else:
            held |= now
        keep = ended & (done_count < quota)
        scores.append(score[keep])
        helds.append(held[keep])
        done_count += ended
        score[ended] = 0
        held[ended] = now[ended]
    envs.close()
    return np.concatenate(scores), np.concatenate(helds)


def _held(info: dict) -> np.ndarray:
    """(B, N_ITEMS) which items each world holds now (the diamond column included)."""
    inventory = np.concatenate([info["inventory"], info["diamond"][:, None]], axis=1)
    return inventory > 0


def summarize(scores: np.ndarray, held: np.ndarray) -> dict:
    """The report: score statistics, per-item rates and the contract lines."""
    n = len(scores)
    mean = float(scores.mean())
    stderr = float(scores.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    rates = {name: float(held[:, T.ITEM[name]].mean()) for name in REPORTED_ITEMS}
    contract = {
        f"mean score <= {MAX_MEAN_SCORE:g}": mean <= MAX_MEAN_SCORE,
        "no wooden pickaxe": rates["wooden_pickaxe"] == 0.0,
    }
    return {
        "env_id": ENV_ID,
        "episodes": n,
        "mean_score": mean,
        "stderr": stderr,
        "max_score": float(scores.max()),
        "item_rates": rates,
        "contract": contract,
        "contract_holds": all(contract.values()),
    }


PROG = "python -m mineworld.calibrate"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=cli.HelpFormatter
    )
    parser.add_argument(
        "--episodes",
        type=cli.positive_int,
        default=200,
        help="episodes to play (default: %(default)s)",
    )
    parser.add_argument(
        "--seed", type=cli.seed, default=0, help="env and policy seed (default: %(default)s)"
    )
    parser.add_argument(
        "--num-envs",
        type=cli.positive_int,
        default=64,
        help="worlds stepped at once (default: %(default)s)",
    )
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    cli.add_debug_flag(parser)
    return cli.run(calibrate, parser.parse_args(argv), PROG)


def calibrate(args: argparse.Namespace) -> int:
    """Play, print the report, and return the exit status: 0 if the contract holds."""
    report = summarize(*random_episodes(args.episodes, args.seed, args.num_envs))
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"{report['env_id']}: uniformly random action vectors, {report['episodes']} episodes, "
            f"seed {args.seed}"
        )
        print(
            f"mean score {report['mean_score']:.3f} +- {report['stderr']:.3f} (standard error), "
            f"max {report['max_score']:g} of {T.MAX_SCORE:g}"
        )
        print("share of episodes that ever held each item:")
        for name, rate in report["item_rates"].items():
            print(f"  {name:<16}{rate:7.3f}")
        for line, holds in report["contract"].items():
            print(f"[{'ok' if holds else 'FAIL'}] {line}")
    return 0 if report["contract_holds"] else 1


if __name__ == "__main__":
    sys.exit(main())
