"""CraftStonePickaxe agent (SEIHAI paper, Method: "The CraftStonePickaxe Agent"): uniform over a
clustered set.

The stone pickaxe and the furnace can be made in either order, so the paper's agent does not learn
an order: at every step it picks one of the CraftStonePickaxe phase's crafting actions (the
Dirichlet-process clusters of the phase's inventory-changing demo actions, from discretize.py)
uniformly at random; executed often enough, the critical actions make both. Nothing is trained; the
artifact records the action set and its provenance.

At the end it plays in mineworld from a reset holding what the phase starts with
(``seihai.phase_starts``) and reports the conditional success rate: the share of episodes that make
both the stone pickaxe and the furnace within the budget.

    python craft_stone.py --data-dir data
        # -> artifacts/craft_stone.pt, runs/<run_name>/craft_stone.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

import seihai
import video
from mineworld import cli
from mineworld.items import INVENTORY_ITEMS, MAX_COUNT

SCRIPT = "craft_stone.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser, "craft_stone", "artifacts/craft_stone.pt", seeds="the action sampling and the envs"
    )
    seihai.add_eval_flags(parser, 32, 300)
    parser.add_argument(
        "--eval-start",
        type=str,
        default=None,
        help="evaluation start inventory as item=count,...; default: seihai.phase_starts() of "
        "the learned thresholds (what the fewest-resources route holds at the phase's start)",
    )
    video.add_capture_video_flag(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    if args.eval_start:
        try:
            parse_inventory(args.eval_start)
        except ValueError as err:
            parser.error(f"argument --eval-start: {err}")
    args.run_name = args.run_name or seihai.default_run_name("craft_stone", args.seed)
    return args


class UniformCraftPolicy:
    """``act(obs, reset_mask, env_ids)`` -> (B, 64): one of the phase's crafting centroids per env,
    uniformly at random (stateless: the last two are accepted for the common interface)."""

    def __init__(self, centroids: np.ndarray, seed: int):
        self.centroids = centroids
        self.rng = np.random.default_rng(seed)

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        batch = len(obs["vector"])
        return self.centroids[self.rng.integers(len(self.centroids), size=batch)]


def load_policy(
    path: str = "artifacts/craft_stone.pt",
    device: str = "cpu",
    expect: dict[str, Any] | None = None,
) -> UniformCraftPolicy:
    """Load the agent (``device`` is accepted for the common interface; nothing runs on it)."""
    payload, meta = seihai.load_artifact(path, expect, script=SCRIPT)
    return UniformCraftPolicy(payload["centroids"], meta["seed"])


def parse_inventory(text: str) -> dict[str, int]:
    """``item=count,...`` -> {item: count}; a ValueError names the part that is not an inventory
    item with a count in [0, MAX_COUNT]."""
    inventory = {}
    for part in filter(None, text.split(",")):
        name, _, count = part.partition("=")
        name = name.strip()
        if name not in INVENTORY_ITEMS or not count.strip().isdigit() or int(count) > MAX_COUNT:
            raise ValueError(
                f"{part!r} is not item=count with an item of {', '.join(INVENTORY_ITEMS)} and a "
                f"count in [0, {MAX_COUNT}]"
            )
        inventory[name] = int(count)
    return inventory


def evaluate(
    policy: UniformCraftPolicy,
    env_kwargs: dict[str, Any],
    start_inventory: dict[str, int],
    episodes: int,
    max_steps: int,
    seed: int,
) -> dict[str, Any]:
    """Conditional success rate: from ``start_inventory`` with the wooden pickaxe in hand, the share
    of episodes whose sparse reward pays the 32 of both the stone pickaxe and the furnace within
    ``max_steps``."""
    result = seihai.crafting_success_rate(
        policy,
        env_kwargs,
        start_inventory,
        "wooden_pickaxe",
        episodes,
        max_steps,
        seed,
        goal_reward=seihai.STONE_TOOL,
        goal_count=2,
    )
    return {**result, "start_inventory": start_inventory}


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Take the CraftStonePickaxe action set from the codebooks, save the agent and evaluate it
    online."""
    start = time.time()
    seihai.seed_everything(args.seed)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": seihai.demos_fingerprint(args.data_dir)}
    )
    centroids = codebooks.craft_stone_actions
    meta = seihai.provenance(SCRIPT, args, codebooks, env_kwargs=codebooks.meta["env_kwargs"])
    seihai.save_artifact(args.out, {"centroids": centroids}, meta)
    print(f"CraftStonePickaxe: uniform over {len(centroids)} crafting actions -> {args.out}")
    metrics: dict[str, Any] = {"n_actions": len(centroids)}
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))
    start_inventory = (
        parse_inventory(args.eval_start)
        if args.eval_start
        else seihai.phase_starts(codebooks.log_threshold, codebooks.stone_threshold)[
            seihai.CRAFT_STONE
        ][0]
    )
    if args.eval_episodes > 0:
        policy = load_policy(args.out, expect={"codebook_fingerprint": codebooks.fingerprint})
        metrics["eval"] = evaluate(
            policy,
            codebooks.meta["env_kwargs"],
            start_inventory,
            args.eval_episodes,
            args.eval_max_steps,
            args.eval_seed,
        )
        print(
            f"online: stone pickaxe and furnace from {start_inventory} within "
            f"{args.eval_max_steps} steps in {metrics['eval']['success_rate']:.1%} of "
            f"{args.eval_episodes} episodes"
        )
        writer.add_scalar("eval/success_rate", metrics["eval"]["success_rate"], 0)
    if args.capture_video:
        metrics["videos"] = video.film_evaluation(
            load_policy(args.out),
            seihai.ENV_ID,
            codebooks.meta["env_kwargs"],
            args,
            "CraftStonePickaxe",
            start=(start_inventory, "wooden_pickaxe"),
        )
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "craft_stone.json", metrics)
    writer.close()
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
