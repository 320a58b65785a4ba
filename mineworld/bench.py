"""Speed benchmark (not a timed test): environment steps per second with random actions.

    python -m mineworld.bench [--json] [--steps N]

Times a single ``ObtainDiamondVectorObf`` env (``gymnasium.make``, with gymnasium's default
wrappers) and ``gymnasium.make_vec(num_envs=64)``. Everything an agent pays for is inside the timed
region: the initial reset, pov rendering, obfuscation both ways, and episode resets (explicit for
the single env, same-step autoreset for the vector env). The policy is not: action vectors are drawn
uniformly from the box beforehand.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode

import mineworld  # noqa: F401 - registers the ids
from mineworld import cli
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW

ENV_ID = "mineworld/ObtainDiamondVectorObf-v0"
POOL = 256  # distinct pre-drawn action batches, cycled


def _actions(rng: np.random.Generator, batch: int) -> np.ndarray:
    return rng.uniform(ACTION_LOW, ACTION_HIGH, (POOL, batch, 64)).astype(np.float32)


def bench_single(steps: int, seed: int = 0) -> tuple[float, int]:
    """Steps/s of one env over ``steps`` steps, and how many episodes ended (each followed by a
    reset)."""
    env = gymnasium.make(ENV_ID)
    actions = _actions(np.random.default_rng(seed), 1)[:, 0]
    ended = 0
    start = time.perf_counter()
    env.reset(seed=seed)
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step({"vector": actions[t % POOL]})
        if terminated or truncated:
            ended += 1
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed, ended


def bench_vector(steps: int, num_envs: int = 64, seed: int = 0) -> tuple[float, int]:
    """Env-steps/s of the native vector env over ``steps`` batched steps, and how many episodes
    ended."""
    envs = gymnasium.make_vec(ENV_ID, num_envs=num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    actions = _actions(np.random.default_rng(seed), num_envs)
    ended = 0
    start = time.perf_counter()
    envs.reset(seed=seed)
    for t in range(steps):
        _, _, terminated, truncated, _ = envs.step({"vector": actions[t % POOL]})
        ended += int((terminated | truncated).sum())
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * num_envs / elapsed, ended


PROG = "python -m mineworld.bench"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=cli.HelpFormatter
    )
    parser.add_argument(
        "--steps",
        type=cli.positive_int,
        default=6000,
        help="steps per env for each measurement; the default is one full ObtainDiamond "
        "episode, so every env resets at least once (default: %(default)s)",
    )
    parser.add_argument(
        "--seed", type=cli.seed, default=0, help="env and action seed (default: %(default)s)"
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help='print one JSON object {"sps_single": ..., "sps_vec64": ...} instead of text',
    )
    cli.add_debug_flag(parser)
    cli.run(report, parser.parse_args(argv), PROG)


def report(args: argparse.Namespace) -> None:
    sps_single, ended_single = bench_single(args.steps, args.seed)
    sps_vec, ended_vec = bench_vector(args.steps, 64, args.seed)
    if args.json:
        print(json.dumps({"sps_single": round(sps_single, 1), "sps_vec64": round(sps_vec, 1)}))
        return
    print(
        f"{ENV_ID}, random actions, pov + obfuscation + resets included, {args.steps} steps per env"
    )
    print(
        f"single env (gymnasium.make):     {sps_single:10,.0f} steps/s   ({ended_single} episodes "
        "ended)"
    )
    print(
        f"vector env (make_vec, 64 envs):  {sps_vec:10,.0f} steps/s   ({ended_vec} episodes ended)"
    )


if __name__ == "__main__":
    main()
