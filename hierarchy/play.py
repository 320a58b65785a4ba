"""Playing a policy on ObtainDiamond: every env's first episode on seeded worlds, Table 3 of them
(``evaluate``), the rollouts shield.py learns from (``record_endings``), the hierarchy's own
paid episodes in the demos' layout, for self-imitation (``record_paid_episodes``), and its steps
in its phases, for finetune_search.py (``record_phase_steps``)."""

from __future__ import annotations

import json
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import finetune_search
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
from mineworld.demonstrator import Episode
from mineworld.demos import trajectory_name, write_episodes
from mineworld.minerl_compat import is_minerl_id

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


CHUNK_STEPS = 64  # steps of an env's streams held raw before they are compressed
DENSE_REWARD = "dense_reward"  # RolloutStep.step_info key of the dense twins' rewards


class _WithDenseRewards(gymnasium.vector.VectorWrapper):
    """Sparse ObtainDiamond envs stepped beside dense twins on the same worlds with the same
    actions: the policy plays the sparse envs as an evaluation does, and each step's info also holds
    what the dense twins paid (``DENSE_REWARD``), which the phases of a recorded episode are read
    from as they are from the dense demos. mineworld's worlds are deterministic, so the twins stay
    in step; their observation vectors are checked to be the same at every step."""

    def __init__(self, envs: gymnasium.vector.VectorEnv, twins: gymnasium.vector.VectorEnv):
        super().__init__(envs)
        self.twins = twins

    def reset(self, *, seed: Any = None, options: Any = None) -> tuple[dict, dict]:
        self.twins.reset(seed=seed, options=options)
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: Any) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, reward, terminated, truncated, info = self.env.step(actions)
        twin_obs, dense, *_ = self.twins.step(actions)
        if not np.array_equal(twin_obs["vector"], obs["vector"]):
            raise RuntimeError("the dense twin envs left the sparse envs' worlds")
        return obs, reward, terminated, truncated, {**info, DENSE_REWARD: dense}

    def close(self, **kwargs: Any) -> None:
        self.twins.close()
        super().close(**kwargs)


class _EpisodeStreams:
    """Every env's streams so far (name -> per-step shape and dtype), CHUNK_STEPS steps at a time
    compressed as they fill: an episode of 6,000 steps holds its povs in a few MB, not 74."""

    def __init__(self, n_envs: int, streams: dict[str, tuple[tuple[int, ...], Any]]):
        self.raw = {
            name: np.zeros((n_envs, CHUNK_STEPS, *shape), dtype)
            for name, (shape, dtype) in streams.items()
        }
        self.filled = np.zeros(n_envs, dtype=np.int64)
        self.chunks: list[list[dict[str, bytes]]] = [[] for _ in range(n_envs)]

    def append(self, rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Append one step of ``values`` (name -> (rows.size, *shape)) to the envs ``rows``."""
        slot = self.filled[rows]
        for name, value in values.items():
            self.raw[name][rows, slot] = value
        self.filled[rows] += 1
        for env in rows[self.filled[rows] == CHUNK_STEPS]:  # 1 in CHUNK_STEPS envs a step
            self.chunks[env].append(
                {name: zlib.compress(raw[env].tobytes(), 1) for name, raw in self.raw.items()}
            )
            self.filled[env] = 0

    def take(self, env: int) -> dict[str, np.ndarray]:
        """Env ``env``'s whole streams (name -> (steps, *shape)), released from memory."""
        taken = {}
        for name, raw in self.raw.items():
            parts = [
                np.frombuffer(zlib.decompress(chunk[name]), raw.dtype).reshape(raw.shape[1:])
                for chunk in self.chunks[env]
            ]
            taken[name] = np.concatenate([*parts, raw[env, : self.filled[env]]])
        self.chunks[env], self.filled[env] = [], 0
        return taken


def dense_env_id(env_id: str) -> str:
    """The dense-reward twin of a mineworld sparse ObtainDiamond env id."""
    if is_minerl_id(env_id) or "ObtainDiamond" not in env_id or "Dense" in env_id:
        raise ValueError(
            f"{env_id}: recording the hierarchy's own episodes needs a sparse mineworld "
            "ObtainDiamond env, whose dense twin replays the same world (MineRL's envs are not "
            "deterministic, so no twin can follow them)"
        )
    return env_id.replace("ObtainDiamond", "ObtainDiamondDense")


def record_paid_episodes(
    policy: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    max_steps: int,
    seed: int,
    out: Path,
    made_with: dict[str, Any],
) -> dict[str, Any]:
    """Play the first episode of ``episodes`` envs from ordinary resets (env i on the world of
    ``seed + i``), as an evaluation plays them, and write to the data root ``out`` every episode
    that was paid a reward, up to and including its last paid step, as a trajectory of the
    ObtainDiamond VectorObf datasets (sparse and dense rewards, the dense ones from twin envs): the
    hierarchy's own successful segments, in the demos' layout, for its agents to learn from beside
    the demos (self-imitation). Returns the episodes played and written, the steps kept and the env
    frames played (twins not counted: they replay the same frames)."""
    envs = _WithDenseRewards(
        mineworld.make_data_vec_env(env_id, episodes, env_kwargs, max_episode_steps=max_steps),
        mineworld.make_data_vec_env(
            dense_env_id(env_id), episodes, env_kwargs, max_episode_steps=max_steps
        ),
    )
    streams = _EpisodeStreams(
        episodes,
        {
            "pov": ((64, 64, 3), np.uint8),
            "vector": ((64,), np.float32),
            "action": ((64,), np.float32),
            "sparse": ((), np.float32),
            "dense": ((), np.float32),
        },
    )
    played, kept = np.zeros(episodes, dtype=np.int64), []

    def finished(step: seihai.RolloutStep) -> Iterator[tuple[str, Episode, dict[str, Any]]]:
        for env in np.flatnonzero(step.live & step.ended):
            steps = streams.take(int(env))
            last = np.flatnonzero(steps["dense"] > 0)
            if not last.size:
                continue
            n = int(last[-1]) + 1
            final = step.step_info["final_obs"][env]
            pov = np.concatenate([steps["pov"], np.asarray(final["pov"])[None]])[: n + 1]
            vector = np.concatenate([steps["vector"], np.asarray(final["vector"])[None]])[: n + 1]
            world = seed + int(env)
            kept.append(n)
            yield (
                trajectory_name(int(env), world),
                Episode(
                    pov=pov,
                    obs_vector=vector.astype(np.float32),
                    action_vector=steps["action"][:n],
                    rewards={
                        "ObtainDiamond": steps["sparse"][:n],
                        "ObtainDiamondDense": steps["dense"][:n],
                    },
                    success=bool(
                        (np.rint(steps["sparse"][:n]).astype(np.int64) & seihai.DIAMOND).any()
                    ),
                ),
                {"world_seed": world, "recorded_by": made_with},
            )

    def rollout() -> Iterator[tuple[str, Episode, dict[str, Any]]]:
        start = time.time()
        for t, step in enumerate(seihai.play_first_episodes(policy, envs, seed, max_steps), 1):
            rows = np.flatnonzero(step.live)
            streams.append(
                rows,
                {
                    "pov": np.asarray(step.obs["pov"])[rows],
                    "vector": np.asarray(step.obs["vector"])[rows],
                    "action": step.action[rows],
                    "sparse": step.reward[rows],
                    "dense": step.step_info[DENSE_REWARD][rows],
                },
            )
            played[rows] += 1
            yield from finished(step)
            if t % PROGRESS_EVERY == 0:
                print(
                    f"  step {t}/{max_steps}: {rows.size} of {episodes} episodes running, "
                    f"{len(kept)} paid episodes written, "
                    f"SPS={int(played.sum() / (time.time() - start))}",
                    flush=True,
                )
        envs.close()

    written = write_episodes(
        out, rollout(), env_kwargs["obf_key"], env_kwargs["texture_key"], made_with
    )
    return {
        "episodes": episodes,
        "written": written,
        "kept_steps": int(sum(kept)),
        "env_frames": int(played.sum()),
    }


class RowBlocks:
    """Rows of ``shape`` and ``dtype`` appended in place into blocks of ``block`` rows allocated
    as they fill: a block of povs (8,192 of 12 KB) is its own memory mapping, so the system gets it
    back once it is freed (small per-step arrays would leave gigabytes in the process's heap)."""

    def __init__(self, dtype: Any, shape: tuple[int, ...] = (), block: int = 8192):
        self.dtype, self.shape, self.block = dtype, shape, block
        self.blocks: list[np.ndarray] = []
        self.used = 0  # rows of the last block

    def __len__(self) -> int:
        return self.block * max(len(self.blocks) - 1, 0) + self.used

    def append(self, rows: np.ndarray) -> None:
        at = 0
        while at < len(rows):
            if not self.blocks or self.used == self.block:
                self.blocks.append(np.empty((self.block, *self.shape), self.dtype))
                self.used = 0
            take = min(len(rows) - at, self.block - self.used)
            self.blocks[-1][self.used : self.used + take] = rows[at : at + take]
            self.used, at = self.used + take, at + take

    def join(self) -> np.ndarray:
        """Every row appended, in order, as one array, releasing the blocks as they are copied: at
        most the result and one block are held."""
        out = np.empty((len(self), *self.shape), self.dtype)
        self.blocks.reverse()
        for at in range(0, len(out), self.block):
            out[at : at + self.block] = self.blocks.pop()[: len(out) - at]
        self.used = 0
        return out


def record_phase_steps(
    hierarchy: Any,
    paths: dict[int, Path],
    codebook: np.ndarray,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    max_steps: int,
    seed: int,
    meta: dict[str, Any],
) -> dict[int, dict[str, Any]]:
    """Play the first episode of ``episodes`` envs from ordinary resets (env i on the world of
    ``seed + i``), as an evaluation plays them, and write finetune_search.py's rollouts of each
    phase of ``paths`` to its path, all from this one play: every step an env spent in the phase
    (the Hierarchy's phase for it at that step), with its pov, its action's nearest ``codebook``
    index, its reward, and whether the episode ended on it, by itself or at the step limit, in the
    order played. The reward is the sparse one, and 1 on the steps the hierarchy counted as an
    event of the counted phase after the phase (the iron threshold's iron ores, which the sparse
    rewards pay only the first of). Returns each phase's file meta: ``meta`` plus the phase, the
    episodes, their mean score, the env frames played and ``play``, the same in every file of one
    play (its frames count once however many agents learn from it)."""
    envs = mineworld.make_data_vec_env(env_id, episodes, env_kwargs, max_episode_steps=max_steps)
    counts = np.zeros((episodes, len(REWARD_BITS)), dtype=np.int64)
    played, start = np.zeros(episodes, dtype=np.int64), time.time()
    pov = envs.single_observation_space["pov"]
    kept = {
        phase: {
            "pov": RowBlocks(pov.dtype, pov.shape),
            "action": RowBlocks(np.int64),
            "reward": RowBlocks(np.float32),
            "episode": RowBlocks(np.int64),
            "step": RowBlocks(np.int64),
            "ended": RowBlocks(bool),
            "terminated": RowBlocks(bool),
        }
        for phase in paths
    }
    # (episodes, max_steps) the steps whose move the hierarchy counted as an event of each
    # counted phase (the goal of the phase before it)
    counted_at = {
        k: np.zeros((episodes, max_steps), dtype=bool)
        for k, (counted, _, _) in enumerate(hierarchy.counted)
        if counted - 1 in paths
    }
    events_seen = np.zeros((episodes, len(hierarchy.counted)), dtype=np.int64)
    for t, step in enumerate(seihai.play_first_episodes(hierarchy, envs, seed, max_steps), 1):
        rows = np.flatnonzero(step.live)
        counts[rows] += reward_counts(step.reward[rows])
        played[rows] += 1
        for k, counted in counted_at.items():
            if t > 1:
                # acting on this step's observation, the hierarchy counted the previous step's move
                events = hierarchy.memory["events"][rows, k]
                counted[rows[events > events_seen[rows, k]], t - 2] = True
                events_seen[rows, k] = events
        for phase, rows_kept in kept.items():
            mine = rows[hierarchy.memory["phase"][rows] == phase]
            for key, value in zip(
                finetune_search.ROLLOUT_KEYS,
                (
                    np.asarray(step.obs["pov"])[mine],
                    seihai.nearest_codebook_action(step.action[mine], codebook),
                    step.reward[mine].astype(np.float32),
                    mine,
                    np.full(mine.size, t - 1, dtype=np.int64),
                    step.ended[mine],
                    step.terminated[mine],
                ),
            ):
                rows_kept[key].append(value)
        if t % PROGRESS_EVERY == 0:
            steps_kept = ", ".join(
                f"{len(kept[phase]['step'])} {seihai.PHASES[phase]}" for phase in kept
            )
            print(
                f"  step {t}/{max_steps}: {rows.size} of {episodes} episodes running, "
                f"steps kept: {steps_kept}, SPS={int(played.sum() / (time.time() - start))}",
                flush=True,
            )
    envs.close()
    names = [seihai.PHASES[phase] for phase in paths]
    play = {
        **meta,
        "phases": names,
        "episodes": episodes,
        "env_frames": int(played.sum()),
        "mean_score": float((counts @ REWARD_BITS).mean()),
    }
    play_id = seihai.hash_strings([json.dumps(play, sort_keys=True, default=str)])
    metas = {}
    for phase, path in paths.items():
        rows = {key: kept[phase].pop(key).join() for key in finetune_search.ROLLOUT_KEYS}
        for k, counted in counted_at.items():
            if hierarchy.counted[k][0] == phase + 1:
                rows["reward"][counted[rows["episode"], rows["step"]]] = 1.0
        file_meta = {**play, "phase": seihai.PHASES[phase], "play": play_id}
        metas[phase] = finetune_search.save_rollouts(path, rows, file_meta)
        del rows  # freed before the next phase's rows are joined
    return metas
