"""What a pixel learner samples from: the replay of an online learner (the role of CleanRL's
``ReplayBuffer``), transitions whose frame stacks are indices into one store of single
observations, filled from the agent's batched env steps or from the demos; and the demos' steps,
read once, that an offline sequence learner cuts its frame stacks and windows from."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mineworld.data import DataPipeline
from seihai.codebooks import nearest_codebook_action
from seihai.rollout import grey, take_rows

OBS_VECTOR_SIZE = 64  # the VectorObf observation vector


class FrameStackReplay:
    """Replay of (stack, action, next stack, done), a stack being ``frame_stack`` indices into a
    store of single observations (a grey frame and the observation vector; a stack's vector is its
    newest observation's). Consecutive stacks share frames, so each frame is stored once, not once
    per stack it is in. Both are fixed-capacity rings; the observation ring must outlast the
    transitions pointing into it."""

    def __init__(self, capacity: int, observation_capacity: int, frame_stack: int):
        # zeros: pages are touched as filled
        self.frames = np.zeros((observation_capacity, 64, 64), dtype=np.uint8)
        self.vectors = np.zeros((observation_capacity, OBS_VECTOR_SIZE), dtype=np.float32)
        self.obs = np.zeros((capacity, frame_stack), dtype=np.int64)
        self.next_obs = np.zeros_like(self.obs)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.done = np.zeros(capacity, dtype=np.float32)
        self.capacity, self.size, self.cursor, self.observation_cursor = capacity, 0, 0, 0

    def add_observations(self, frames: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        """Store (n, 64, 64) grey frames with their (n, 64) observation vectors; returns their (n,)
        indices."""
        index = (self.observation_cursor + np.arange(len(frames))) % len(self.frames)
        self.frames[index], self.vectors[index] = frames, vectors
        self.observation_cursor = (self.observation_cursor + len(frames)) % len(self.frames)
        return index

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        next_obs: np.ndarray,
        done: np.ndarray,
    ) -> None:
        """Append n transitions in row order; ``obs`` and ``next_obs`` are (n, frame_stack)
        observation indices."""
        index = (self.cursor + np.arange(len(action))) % self.capacity
        self.obs[index], self.action[index], self.next_obs[index], self.done[index] = (
            obs,
            action,
            next_obs,
            done,
        )
        self.cursor, self.size = (
            (self.cursor + len(action)) % self.capacity,
            min(self.size + len(action), self.capacity),
        )

    def first_stacks(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Store the observations of envs starting an episode; returns their stacks: the first one,
        repeated."""
        first = self.add_observations(grey(obs["pov"]), obs["vector"])
        return np.repeat(first[:, None], self.obs.shape[1], axis=1)

    def add_step(
        self,
        stack: np.ndarray,
        action: np.ndarray,
        next_obs: dict[str, np.ndarray],
        done: np.ndarray,
        obs: dict[str, np.ndarray],
        ended: np.ndarray,
    ) -> np.ndarray:
        """Add one batched env step, each env's (stack, action, next stack, done), and return the
        stacks to act on next: a next stack ends with its own episode's last observation
        (``next_obs``), never the new episode's; rows that ``ended`` start afresh at ``obs``."""
        newest = self.add_observations(grey(next_obs["pov"]), next_obs["vector"])
        next_stack = np.concatenate([stack[:, 1:], newest[:, None]], axis=1)
        self.add(stack, action, next_stack, done)
        if ended.any():
            next_stack[ended] = self.first_stacks(take_rows(obs, np.flatnonzero(ended)))
        return next_stack

    def stacks(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(frames (n, k, 64, 64), newest vectors (n, 64)) of the stacks given as (n, k) observation
        indices."""
        return self.frames[index], self.vectors[index[:, -1]]

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
        """n uniform transitions: (frames, vector, action, next frames, next vector, done)."""
        index = rng.integers(self.size, size=n)
        return (
            *self.stacks(self.obs[index]),
            self.action[index],
            *self.stacks(self.next_obs[index]),
            self.done[index],
        )


def agent_observation_capacity(buffer_size: int, num_envs: int, frame_stack: int) -> int:
    """Observations the agent's transitions can point to: a step stores one per env, plus the first
    observation of every episode that ends, and a transition's stack reaches ``frame_stack`` steps
    back."""
    steps = -(-buffer_size // num_envs) + frame_stack + 1
    return 2 * num_envs * steps


class DemoSteps:
    """Every step of a dataset's demos, read once: grey frames, observation vectors, nearest set
    actions (and the one before each step, ``len(actions)`` at a demo's start), and where each demo
    starts, so that frame stacks and sequences are cut on the fly without copying the data k
    times."""

    def __init__(self, pipe: DataPipeline, actions: np.ndarray):
        frames, vectors, labels, lengths = [], [], [], []
        for name in pipe.get_trajectory_names():
            traj = pipe.load_trajectory(name)
            frames.append(grey(traj.pov[:-1]))
            vectors.append(np.asarray(traj.obs_vector[:-1], dtype=np.float32))
            labels.append(nearest_codebook_action(traj.action_vector, actions))
            lengths.append(len(traj))
        self.frames, self.vectors = np.concatenate(frames), np.concatenate(vectors)
        self.labels = np.concatenate(labels)
        self.lengths = np.array(lengths)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.prev_labels = np.concatenate([[len(actions)], self.labels[:-1]])
        self.prev_labels[self.starts] = len(actions)
        self.demo = np.repeat(np.arange(len(lengths)), self.lengths)

    def stacks(self, index: np.ndarray, k: int) -> np.ndarray:
        """(*index.shape, k, 64, 64) the k frames up to each step, the demo's first frame repeated
        before it."""
        history = index[..., None] + np.arange(1 - k, 1)
        return self.frames[np.maximum(history, self.starts[self.demo[index]][..., None])]

    def streams(
        self, demos: np.ndarray, n_streams: int, seq_len: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lay ``demos`` (in the order given) end to end on ``n_streams`` parallel streams, each
        demo padded to whole ``seq_len`` windows: (S, W, seq_len) step indices (-1 pads) and (S, W)
        flags of the windows that start a demo. A recurrent state carried from window to window
        along a stream and zeroed where a demo starts sees each demo from its first step on, as the
        policy's state runs through a whole episode."""
        windows = -(-self.lengths // seq_len)
        assigned: list[list[int]] = [[] for _ in range(n_streams)]
        load = np.zeros(n_streams, dtype=np.int64)
        for d in demos:  # each demo to the stream with the fewest windows so far
            stream = int(load.argmin())
            assigned[stream].append(d)
            load[stream] += windows[d]
        index = np.full((n_streams, int(load.max()), seq_len), -1, dtype=np.int64)
        first = np.zeros(index.shape[:2], dtype=bool)
        for stream, stream_demos in enumerate(assigned):
            w = 0
            for d in stream_demos:
                steps = np.arange(windows[d] * seq_len)
                index[stream, w : w + windows[d]] = np.where(
                    steps < self.lengths[d], self.starts[d] + steps, -1
                ).reshape(-1, seq_len)
                first[stream, w] = True
                w += windows[d]
        return index, first


def demo_replay(
    pipe: DataPipeline,
    actions: np.ndarray,
    frame_stack: int,
    frame_skip: int,
    stop: Callable[[np.ndarray], int],
) -> FrameStackReplay:
    """Every demo step t (every ``frame_skip``-th) before ``stop(reward)`` as (stack at t, nearest
    action of ``actions`` at t, stack at t + skip), never done (a demo's end is bootstrapped like
    any state). Only every skip-th observation is kept."""
    names = pipe.get_trajectory_names()
    counts = []  # transitions per demo, from its rewards alone, so the store is allocated once
    for name in names:
        last = stop(pipe.load_trajectory(name, include_pov=False).reward)
        counts.append(len(range(0, last - frame_skip + 1, frame_skip)))
    demos = FrameStackReplay(sum(counts), sum(counts) + len(names), frame_stack)
    for name, count in zip(names, counts):
        if count == 0:
            continue
        traj = pipe.load_trajectory(name)
        # the observations at the steps and the last step's next
        kept = frame_skip * np.arange(count + 1)
        first = demos.add_observations(grey(traj.pov[kept]), traj.obs_vector[kept])[0]
        # (n, k)
        history = first + np.clip(
            np.arange(count)[:, None] + np.arange(1 - frame_stack, 1), 0, None
        )
        labels = nearest_codebook_action(traj.action_vector[kept[:-1]], actions)
        demos.add(history, labels, history + 1, np.zeros(count))
    return demos


def step_repeated(
    envs: Any, action: np.ndarray, repeats: int, count: Callable[[np.ndarray], np.ndarray]
) -> tuple[
    dict[str, np.ndarray], np.ndarray, np.ndarray, dict[str, np.ndarray], np.ndarray, np.ndarray
]:
    """Repeat ``action`` for ``repeats`` frames of a batched env, summing ``count(reward)`` (an int
    per row) of every frame. A row whose episode ends on a sub-step keeps its final observation as
    its transition's end (the rest of the repeats play in its next episode, counted there).
    Returns (obs, counts of the ended/continuing episode, counts of new episodes, next obs of the
    transition (a dict like obs), terminated, ended)."""
    n = len(action)
    counts, new_counts = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    terminated, ended = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    final_obs = None
    for _ in range(repeats):
        obs, reward, term, trunc, info = envs.step({"vector": action})
        got = count(reward)
        counts += np.where(ended, 0, got)
        new_counts += np.where(ended, got, 0)
        newly = (term | trunc) & ~ended
        if newly.any():
            final_obs = (
                {key: value.copy() for key, value in obs.items()}
                if final_obs is None
                else final_obs
            )
            for i in np.flatnonzero(newly):
                for key in final_obs:
                    final_obs[key][i] = info["final_obs"][i][key]
            terminated |= term & newly
            ended |= newly
    next_obs = obs
    if final_obs is not None:  # the ended rows' last observations, the others' current ones
        next_obs = final_obs
        for key in next_obs:
            next_obs[key][~ended] = obs[key][~ended]
    return obs, counts, new_counts, next_obs, terminated, ended
