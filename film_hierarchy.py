"""Film a trained hierarchy from any start (a named diagnostic, for people only): the SEIHAI
hierarchy that run_hierarchy.py made under ``--artifacts``, played from an empty inventory or from
a phase's start (``--start log=5``: where CraftWoodenPickaxe takes over), through video.py's
recorder. Nothing is trained here.

    python film_hierarchy.py --artifacts artifacts --start log=5 --max-steps 1500 \
        --out videos/from_logs
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import seihai
import video
from hierarchy.components import AGENTS, CODEBOOKS, SCHEDULER
from hierarchy.policy import Hierarchy
from mineworld import cli, items


def start_inventory(text: str) -> dict[str, int]:
    """argparse type of ``--start``: ``item=count,...`` of MineRL's inventory items, counts at least
    1."""
    held = {}
    for part in filter(None, text.split(",")):
        name, _, count = (x.strip() for x in part.partition("="))
        if name not in items.INVENTORY_ITEMS or not count.isdigit() or int(count) < 1:
            raise argparse.ArgumentTypeError(
                f"{part!r} is not item=count with an item of {items.INVENTORY_ITEMS} and a count "
                "of at least 1"
            )
        held[name] = int(count)
    return held


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    parser.add_argument(
        "--artifacts",
        type=str,
        default="artifacts",
        help="run_hierarchy.py's directory of codebooks, agents and scheduler (all must be there)",
    )
    parser.add_argument(
        "--env-id",
        type=cli.env_id,
        default=seihai.ENV_ID,
        help="the env played (sparse ObtainDiamond)",
    )
    parser.add_argument(
        "--episodes",
        type=cli.positive_int,
        default=video.EPISODES,
        help="episodes filmed, one per env",
    )
    parser.add_argument(
        "--max-steps", type=cli.positive_int, default=6000, help="step limit of each episode"
    )
    parser.add_argument(
        "--eval-seed",
        type=seihai.eval_seed,
        default="tuning",
        help="worlds: tuning, reporting or a world seed (env i plays seed + i), as "
        "run_hierarchy.py's",
    )
    parser.add_argument(
        "--start",
        type=start_inventory,
        default={},
        help="start inventory as item=count,... (e.g. log=5, where CraftWoodenPickaxe takes over); "
        "default: an empty one, as the evaluation",
    )
    parser.add_argument(
        "--start-equipped",
        choices=items.MAINHAND,
        default=None,
        help="item in hand at the start (default: none)",
    )
    parser.add_argument(
        "--out",
        type=cli.output_dir,
        default=None,
        help="directory of the videos (default: videos/<artifacts directory name>/hierarchy)",
    )
    parser.add_argument(
        "--device", type=seihai.torch_device, default="cpu", help="torch device of the agents"
    )
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.out = args.out or str(Path("videos") / Path(args.artifacts).name / "hierarchy")
    return args


def main(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Film the hierarchy that run_hierarchy.py made under ``--artifacts``."""
    artifacts = Path(args.artifacts)
    codebooks = seihai.load_codebooks(artifacts / CODEBOOKS.artifact)
    expect = {"codebook_fingerprint": codebooks.fingerprint}

    def load(component: Any) -> Any:
        return component.script.load_policy(
            str(artifacts / component.artifact), args.device, expect=expect
        )

    hierarchy = Hierarchy(load(SCHEDULER), [load(c) for c in AGENTS])
    return video.record_hierarchy_episodes(
        hierarchy,
        args.env_id,
        codebooks.meta["env_kwargs"],
        args.episodes,
        args.max_steps,
        args.eval_seed,
        args.out,
        start_inventory=args.start or None,
        start_equipped=args.start_equipped,
    )


if __name__ == "__main__":
    cli.run(main, parse_args())
