"""Stable-Baselines3's PPO on mineworld's Treechop, through mineworld.wrappers.BoxAction.

Not part of SEIHAI: an example of the world serving a third-party RL library as it is. PPO's
``MultiInputPolicy`` takes the VectorObf observation (``pov`` image and ``vector``) as it comes;
BoxAction exposes the obfuscated action as the Box SB3 needs. A few thousand steps show that it
runs, not that PPO learns Treechop (the paper's point: it needs the demonstrations).

    pip install -r requirements-sb3.txt
    python examples/sb3_ppo_treechop.py --total-timesteps 4096
    python examples/sb3_ppo_treechop.py --env-id MineRLTreechopVectorObf-v0  # where minerl is
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

import mineworld
from mineworld import cli
from mineworld.wrappers import BoxAction


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--env-id",
        default="mineworld/TreechopVectorObf-v0",
        help="a VectorObf env id: mineworld's, or MineRL's where minerl is installed",
    )
    parser.add_argument(
        "--total-timesteps",
        type=cli.positive_int,
        default=4096,
        help="PPO's env steps, over all envs",
    )
    parser.add_argument(
        "--n-envs",
        type=cli.positive_int,
        default=4,
        help="envs stepped together (SB3's DummyVecEnv)",
    )
    parser.add_argument(
        "--n-steps",
        type=cli.positive_int,
        default=256,
        help="PPO's rollout length per env before each update",
    )
    parser.add_argument(
        "--max-episode-steps",
        type=cli.positive_int,
        default=500,
        help="each episode's step limit (Treechop's own is 2000)",
    )
    parser.add_argument(
        "--eval-episodes",
        type=cli.positive_int,
        default=4,
        help="episodes of the trained policy to report (deterministic actions)",
    )
    parser.add_argument("--seed", type=int, default=1, help="SB3's seed: envs, torch and numpy")
    return parser.parse_args(argv)


def train(args: argparse.Namespace) -> dict[str, float]:
    """Train PPO, then play it; returns the figures it prints."""
    env_kwargs = {"max_episode_steps": args.max_episode_steps}
    envs = make_vec_env(
        lambda: BoxAction(mineworld.make_env(args.env_id, **env_kwargs)),
        n_envs=args.n_envs,
        seed=args.seed,
    )
    model = PPO(
        "MultiInputPolicy", envs, n_steps=args.n_steps, batch_size=64, seed=args.seed, verbose=1
    )
    # SB3's progress to stdout and runs/<run name>/progress.csv (without a logger of its own, SB3
    # makes an empty folder in the temp directory on every run)
    run_dir = os.path.join("runs", f"sb3_ppo_treechop__{args.seed}__{int(time.time())}")
    model.set_logger(configure(run_dir, ["stdout", "csv"]))
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps)
    sps = args.total_timesteps / (time.time() - start)
    returns, _ = evaluate_policy(
        model, envs, n_eval_episodes=args.eval_episodes, return_episode_rewards=True
    )
    envs.close()
    result = {"SPS": sps, "mean_return": float(np.mean(returns)), "episodes": len(returns)}
    print(
        f"PPO on {args.env_id}: {args.total_timesteps} steps at SPS={sps:.0f}; "
        f"{len(returns)} episodes of the trained policy: mean return {result['mean_return']:.2f}"
    )
    return result


if __name__ == "__main__":
    cli.run(train, parse_args())
