"""Playing a policy on ObtainDiamond: every env's first episode on seeded worlds, Table 3 of them
(``evaluate``), and the rollouts shield.py learns from (``record_endings``)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

import mineworld
import seihai
import shield
from hierarchy.milestones import (
    MILESTONES,
    REWARD_BITS,
    median_milestone_steps,
    milestone_index,
    reward_counts,
    table3,
)

PROGRESS_EVERY = 500  # evaluation steps between progress lines


def play_obtain_diamond(
    policy: Any, env_id: str, env_kwargs: dict[str, Any], episodes: int, max_steps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episodes, len(REWARD_BITS)) reward values each env's first ObtainDiamond episode was paid
    (sparse env ``env_id``, ``max_steps`` steps at most; env i plays the world of ``seed + i``),
    (episodes,) its steps, and (episodes, len(MILESTONES)) the step at which it first reached each
    milestone or one beyond it (-1: never). ``policy.act(obs, reset_mask, env_ids)`` acts only for
    the episodes still running."""
    envs = mineworld.make_data_vec_env(env_id, episodes, env_kwargs, max_episode_steps=max_steps)
    counts, steps = (
        np.zeros((episodes, len(REWARD_BITS)), dtype=np.int64),
        np.zeros(episodes, dtype=np.int64),
    )
    reached_at = np.full((episodes, len(MILESTONES)), -1, dtype=np.int64)
    reached_at[:, 0] = 0
    start = time.time()
    for t, step in enumerate(seihai.play_first_episodes(policy, envs, seed, max_steps), start=1):
        counts[step.live] += reward_counts(step.reward[step.live])
        steps += step.live
        furthest = milestone_index(counts)
        new = (reached_at < 0) & (np.arange(len(MILESTONES)) <= furthest[:, None])
        reached_at[new] = t
        if t % PROGRESS_EVERY == 0:
            print(
                f"  step {t}/{max_steps}: {int(step.live.sum())} of {episodes} episodes running, "
                f"mean score so far {(counts @ REWARD_BITS).mean():.2f}, "
                f"SPS={int(t * episodes / (time.time() - start))}",
                flush=True,
            )
    envs.close()
    return counts, steps, reached_at


def evaluate(
    policy: Any, env_id: str, env_kwargs: dict[str, Any], episodes: int, max_steps: int, seed: int
) -> dict[str, Any]:
    """Play, then Table 3 of the episodes (plus their raw per-episode scores, milestones and the
    steps at which they reached each milestone), the median step of each milestone, and how many
    episodes ended before ``max_steps`` without the diamond (in mineworld: died in lava)."""
    start = time.time()
    counts, steps, reached_at = play_obtain_diamond(
        policy, env_id, env_kwargs, episodes, max_steps, seed
    )
    scores, milestones = counts @ REWARD_BITS, milestone_index(counts)
    diamond = MILESTONES.index(("SearchDiamond", "diamond"))
    return {
        **table3(milestones, scores),
        "median_steps": median_milestone_steps(reached_at),
        "ended_early": int(((steps < max_steps) & (milestones < diamond)).sum()),
        "scores": scores.tolist(),
        "milestones": milestones.tolist(),
        "milestone_steps": reached_at.tolist(),
        "episode_steps": steps.tolist(),
        "max_steps": max_steps,
        "seed": seed,
        "env_steps": int(steps.sum()),
        "batched_steps": int(steps.max(initial=0)),
        "wall_seconds": time.time() - start,
    }


ENDING_STEPS = 16  # steps kept before each episode's early end (shield.py's fatal row is the last)
OTHER_STEP_SHARE = 0.004  # share of all the other steps kept, a sample of the ordinary ones


def record_endings(
    policy: Any,
    codebook: np.ndarray,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    max_steps: int,
    seed: int,
    path: Path,
    meta: dict[str, Any],
) -> dict[str, Any]:
    """Play the first episode of ``episodes`` envs from ordinary resets (env i on the world of
    ``seed + i``) and write shield.py's rollouts to ``path``: the last ENDING_STEPS steps of every
    episode that ended by itself without being paid on its last step (``ended`` marks that step),
    and a random OTHER_STEP_SHARE of the other steps. Each row holds the grey pov, the action's
    nearest ``codebook`` index and the env (``episode``). Returns the file's meta: ``meta`` plus
    the episodes, the env frames played and a fingerprint of the rows."""
    rng = np.random.default_rng(seed)
    frames = np.zeros((episodes, ENDING_STEPS, 64, 64), dtype=np.uint8)  # each env's last steps
    actions = np.zeros((episodes, ENDING_STEPS), dtype=np.int64)
    played = np.zeros(episodes, dtype=np.int64)
    kept: dict[str, list[np.ndarray]] = {key: [] for key in shield.ROLLOUT_KEYS}

    def keep(env: np.ndarray, frame: np.ndarray, action: np.ndarray, ended: np.ndarray) -> None:
        for key, value in zip(shield.ROLLOUT_KEYS, (frame, action, ended, env)):
            kept[key].append(value)

    # no rows yet, with the arrays' shapes: a file without any is still readable
    keep(
        np.zeros(0, np.int64),
        np.zeros((0, 64, 64), np.uint8),
        np.zeros(0, np.int64),
        np.zeros(0, bool),
    )
    envs = mineworld.make_data_vec_env(env_id, episodes, env_kwargs, max_episode_steps=max_steps)
    start, endings = time.time(), 0
    for t, step in enumerate(seihai.play_first_episodes(policy, envs, seed, max_steps), start=1):
        rows = np.flatnonzero(step.live)
        slot = played[rows] % ENDING_STEPS
        frames[rows, slot] = seihai.grey(np.asarray(step.obs["pov"])[rows])
        actions[rows, slot] = seihai.nearest_codebook_action(step.action[rows], codebook)
        played[rows] += 1
        fatal = step.terminated[rows] & (step.reward[rows] <= 0)
        other = ~fatal & (rng.random(rows.size) < OTHER_STEP_SHARE)
        sample, sample_slot = rows[other], slot[other]
        keep(
            sample,
            frames[sample, sample_slot],
            actions[sample, sample_slot],
            np.zeros(sample.size, dtype=bool),
        )
        for env in rows[fatal]:  # a few envs a step at most
            back = np.arange(min(ENDING_STEPS, played[env]))[::-1]  # oldest first
            ring = (played[env] - 1 - back) % ENDING_STEPS
            keep(np.full(back.size, env), frames[env, ring], actions[env, ring], back == 0)
        endings += int(fatal.sum())
        if t % PROGRESS_EVERY == 0:
            print(
                f"  step {t}/{max_steps}: {rows.size} of {episodes} episodes running, {endings} "
                f"ended unpaid so far, SPS={int(played.sum() / (time.time() - start))}",
                flush=True,
            )
    envs.close()
    rows = {key: np.concatenate(value) for key, value in kept.items()}
    return shield.save_rollouts(
        path, rows, {**meta, "episodes": episodes, "env_frames": int(played.sum())}
    )
