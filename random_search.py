"""RandomSearch agent (SEIHAI paper, Method: "The RandomSearch Agent"): DigStone mixed with random
actions.

At every step each env takes a uniformly random action of the phase's action set with probability
equal to its exploration threshold, and otherwise the DigStone agent's action within that set. The
threshold rises linearly over the episode from ``--start-threshold`` to 1, reached after
``--steps-to-one`` steps, so the agent first digs like DigStone and then searches ever more randomly
for iron ore, wherever it is. The action set is the codebook actions the demonstrators took in at
least ``--min-action-share`` of the RandomSearch phase's steps: it holds equipping the stone
pickaxe, which the agent must do first (it takes over with the wooden pickaxe in hand, and iron ore
needs stone), and not equipping the wooden one, which DigStone learned. Nothing is trained (0 env
frames): the artifact holds the action set, the exploration flags and the DigStone checkpoint it
builds on (loaded with ``digstone.load_policy``; its bytes' hash is kept, so a retrained DigStone is
refused until this is re-run).

At the end it plays from a reset holding the RandomSearch start (the stone pickaxe just crafted, the
wooden one in hand: seihai.phase_starts) and reports the conditional success rate: the share of
episodes whose sparse ObtainDiamond reward pays for the first iron ore (64) within the budget,
beside pure DigStone (threshold 0) and pure random actions (threshold 1).

    python random_search.py --data-dir data
        # -> artifacts/random_search.pt, runs/<run_name>/random_search.json
"""

from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path
from typing import Any

import numpy as np

import digstone
import seihai
import video
from mineworld import cli

SCRIPT = "random_search.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "random_search",
        "artifacts/random_search.pt",
        seeds="the random actions and the envs",
    )
    parser.add_argument(
        "--digstone", type=str, default="artifacts/digstone.pt", help="checkpoint of digstone.py"
    )
    parser.add_argument(
        "--min-action-share",
        type=cli.fraction,
        default=0.001,
        help="the phase's action set: codebook actions that are at least this share of the "
        "RandomSearch demo steps (0: all 60)",
    )
    parser.add_argument(
        "--start-threshold",
        type=cli.fraction,
        default=0.0,
        help="exploration threshold (probability of a random action) when the agent takes over",
    )
    parser.add_argument(
        "--steps-to-one",
        type=cli.positive_int,
        default=6000,
        help="steps after the agent takes an env over in which the threshold rises linearly from "
        "the start value to 1 (the default is ObtainDiamond's episode limit)",
    )
    seihai.add_eval_flags(parser, 64, 3000)
    video.add_capture_video_flag(parser)
    seihai.add_compute_flags(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("random_search", args.seed)
    return args


def exploration_threshold(step: np.ndarray, start: float, steps_to_one: int) -> np.ndarray:
    """Probability of a random action at each env's episode step: linear from ``start`` to 1 at
    ``steps_to_one``."""
    return np.minimum(1.0, start + (1.0 - start) * np.asarray(step) / max(1, steps_to_one))


class RandomSearchPolicy:
    """DigStone's action within the ``allowed`` set, replaced by a uniformly random one of the set
    with the exploration threshold's probability. Stateful (each env's episode step, DigStone's
    frame stack): ``act(obs, reset_mask, env_ids)`` takes the rows that start a new episode and
    which envs of the batch the rows are (None: all of them; a batch of another size starts
    afresh)."""

    def __init__(
        self,
        dig_stone: digstone.DigStonePolicy,
        allowed: np.ndarray,
        start: float,
        steps_to_one: int,
        seed: int,
    ):
        self.dig_stone, self.start, self.steps_to_one = dig_stone, start, steps_to_one
        self.random_actions = dig_stone.codebook[allowed]
        # DigStone's own actions that are also this phase's; all of the phase's if the two sets do
        # not meet.
        both = allowed & dig_stone.allowed
        self.dig_stone_allowed = both if both.any() else allowed
        self.rng = np.random.default_rng(seed)
        self.memory = seihai.EnvMemory(step=np.int64(0))  # each env's episode step

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        batch = len(obs["pov"])
        rows, fresh = self.memory.rows(batch, reset_mask, env_ids)
        step = self.memory["step"][rows]
        # DigStone acts every step, so its frame stack stays current.
        action = self.dig_stone.act(obs, fresh, env_ids, allowed=self.dig_stone_allowed)
        explore = self.rng.random(batch) < exploration_threshold(
            step, self.start, self.steps_to_one
        )
        action[explore] = self.random_actions[
            self.rng.integers(len(self.random_actions), size=int(explore.sum()))
        ]
        self.memory["step"][rows] = step + 1
        return action


def file_hash(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def load_policy(
    path: str = "artifacts/random_search.pt",
    device: str = "cpu",
    expect: dict[str, Any] | None = None,
) -> RandomSearchPolicy:
    """Load the agent and the DigStone checkpoint it names, refusing either if ``expect`` disagrees
    or if the DigStone file changed since this agent was made."""
    payload, meta = seihai.load_artifact(path, expect, script=SCRIPT, payload_keys=("allowed",))
    if file_hash(meta["digstone_path"]) != meta["digstone_hash"]:
        raise seihai.ArtifactMismatchError(
            f"{path} was made with another {meta['digstone_path']} (its hash changed); rerun "
            "random_search.py"
        )
    dig_stone = digstone.load_policy(
        meta["digstone_path"], device, expect={"codebook_fingerprint": meta["codebook_fingerprint"]}
    )
    flags = meta["flags"]
    return RandomSearchPolicy(
        dig_stone, payload["allowed"], flags["start_threshold"], flags["steps_to_one"], meta["seed"]
    )


def phase_action_support(
    demos: seihai.Demos, codebooks: seihai.Codebooks, min_share: float
) -> np.ndarray:
    """(60,) bool: the codebook actions that are at least ``min_share`` of the RandomSearch phase's
    demo steps."""
    data = seihai.phased_transitions(demos, codebooks.log_threshold, codebooks.stone_threshold)
    rows = data.phase == seihai.RANDOM_SEARCH
    if not rows.any():
        raise ValueError(
            f"none of the {len(demos.names)} demos reaches the RandomSearch phase; make a larger "
            "dataset"
        )
    actions = seihai.nearest_codebook_action(data.action_vector[rows], codebooks.discrete_actions)
    return seihai.action_support(actions, len(codebooks.discrete_actions), min_share)


def evaluate(
    policy: Any,
    env_kwargs: dict[str, Any],
    log_threshold: int,
    stone_threshold: int,
    episodes: int,
    max_steps: int,
    seed: int,
) -> dict[str, Any]:
    """Conditional success rate: from the RandomSearch start (wooden pickaxe in hand), the share of
    episodes whose sparse reward pays for the first iron ore within ``max_steps``."""
    start_inventory, equipped = seihai.phase_starts(log_threshold, stone_threshold)[
        seihai.RANDOM_SEARCH
    ]
    result = seihai.crafting_success_rate(
        policy,
        env_kwargs,
        start_inventory,
        equipped,
        episodes,
        max_steps,
        seed,
        goal_reward=seihai.IRON_ORE,
    )
    return {**result, "start_inventory": start_inventory}


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Build the agent on the DigStone checkpoint, save it and evaluate it online; returns the
    metrics."""
    start = time.time()
    seihai.seed_everything(args.seed)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    env_kwargs = demos.env_kwargs
    # which pins the data, so its obfuscation too
    expect = {"codebook_fingerprint": codebooks.fingerprint}
    # refuse a mismatched one before saving
    digstone.load_policy(args.digstone, args.device, expect=expect)
    allowed = phase_action_support(demos, codebooks, args.min_action_share)
    print(f"RandomSearch acts among {allowed.sum()} of {len(allowed)} codebook actions")
    meta = seihai.provenance(
        SCRIPT,
        args,
        codebooks,
        env_kwargs=env_kwargs,
        env_frames=0,
        digstone_path=str(args.digstone),
        digstone_hash=file_hash(args.digstone),
    )
    seihai.save_artifact(args.out, {"allowed": allowed}, meta)
    metrics: dict[str, Any] = {"env_frames": 0}
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))
    if args.eval_episodes > 0:
        policy = load_policy(args.out, args.device, expect=expect)
        variants = {
            "random_search": policy,
            "digstone_only": RandomSearchPolicy(policy.dig_stone, allowed, 0.0, 10**9, args.seed),
            "random_actions": RandomSearchPolicy(policy.dig_stone, allowed, 1.0, 1, args.seed),
        }
        metrics["eval"] = {
            label: evaluate(
                acting,
                env_kwargs,
                codebooks.log_threshold,
                codebooks.stone_threshold,
                args.eval_episodes,
                args.eval_max_steps,
                args.eval_seed,
            )
            for label, acting in variants.items()
        }
        metrics["eval_env_frames"] = sum(
            r["episodes"] * r["max_steps"] for r in metrics["eval"].values()
        )
        for label, result in metrics["eval"].items():
            print(
                f"online {label}: iron ore from {result['start_inventory']} within "
                f"{args.eval_max_steps} steps in {result['success_rate']:.1%} of "
                f"{args.eval_episodes} episodes"
            )
            writer.add_scalar(f"eval/{label}/success_rate", result["success_rate"], 0)
    if args.capture_video:
        phase_start = seihai.phase_starts(codebooks.log_threshold, codebooks.stone_threshold)
        metrics["videos"] = video.film_evaluation(
            load_policy(args.out, args.device),
            seihai.ENV_ID,
            env_kwargs,
            args,
            "RandomSearch",
            start=phase_start[seihai.RANDOM_SEARCH],
        )
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "random_search.json", metrics)
    writer.close()
    print(
        f"env_frames=0 (eval at most {metrics.get('eval_env_frames', 0)}) -> {args.out} "
        f"({metrics['wall_seconds']:.1f}s)"
    )
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
