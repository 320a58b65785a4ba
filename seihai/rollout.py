"""The one evaluation rollout every policy plays through (``play_first_episodes``), what a policy
remembers of each env between steps (``EnvMemory``, ``FrameStack``), the pixel agents' grey pov,
and the success rates of a phase played from its start."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any, NamedTuple

import gymnasium
import numpy as np

import mineworld.data  # also registers the mineworld envs
from mineworld import cli
from seihai.phases import (
    CHOP_TREE,
    CRAFT_IRON,
    CRAFT_STONE,
    CRAFT_WOODEN,
    DIG_STONE,
    ENV_ID,
    RANDOM_SEARCH,
    SEARCH_DIAMOND,
)


def phase_starts(
    log_threshold: int, stone_threshold: int, iron_threshold: int | None = None
) -> dict[int, tuple[dict[str, int], str]]:
    """Phase -> (start inventory, item in hand) for evaluating one phase from a reset: the state at
    each division point on the fewest-resources route the learned thresholds allow (the paper's five
    phases; all seven with an ``iron_threshold``). An evaluation setting written from the game's
    recipes, never shown to an agent: ``log_threshold`` logs make 4 planks each; the crafting table
    (4 planks, left placed behind), sticks (2 planks make 4) and the wooden pickaxe (3 planks, 2
    sticks) leave 4 x logs - 9 planks and 2 sticks; the stone pickaxe (3 cobblestones, 2 sticks) and
    the furnace (8) leave ``stone_threshold`` - 11 cobblestones. RandomSearch starts with the wooden
    pickaxe still in hand: the stone pickaxe has just been crafted, and equipping it is the new
    phase's first step. CraftIronPickaxe starts with ``iron_threshold`` iron ores, the stone pickaxe
    in hand and the furnace still held (no coal: planks are the fuel); the iron pickaxe takes 3
    ingots (3 ores, 3 planks of fuel), 2 sticks (2 planks) and a table placed near (4 planks), so
    SearchDiamond starts with 4 x logs - 18 planks, 2 sticks and the ores beyond 3, the stone
    pickaxe in hand."""
    planks = 4 * log_threshold - 9
    cobblestone = max(0, stone_threshold - 11)
    starts = {
        CHOP_TREE: ({}, "none"),
        CRAFT_WOODEN: ({"log": log_threshold}, "none"),
        DIG_STONE: ({"planks": planks, "stick": 2, "wooden_pickaxe": 1}, "wooden_pickaxe"),
        CRAFT_STONE: (
            {"planks": planks, "stick": 2, "wooden_pickaxe": 1, "cobblestone": stone_threshold},
            "wooden_pickaxe",
        ),
        RANDOM_SEARCH: (
            {
                "planks": planks,
                "wooden_pickaxe": 1,
                "stone_pickaxe": 1,
                "furnace": 1,
                "cobblestone": cobblestone,
            },
            "wooden_pickaxe",
        ),
    }
    if iron_threshold is None:
        return starts
    held = {"wooden_pickaxe": 1, "stone_pickaxe": 1, "cobblestone": cobblestone}
    starts[CRAFT_IRON] = (
        {**held, "planks": planks, "furnace": 1, "iron_ore": iron_threshold},
        "stone_pickaxe",
    )
    after = {
        **held,
        "planks": max(0, planks - 9),
        "stick": 2,
        "iron_ore": max(0, iron_threshold - 3),
    }
    starts[SEARCH_DIAMOND] = ({**after, "iron_pickaxe": 1}, "stone_pickaxe")
    return starts


def take_rows(obs: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    """The observations of the env rows ``rows`` of a batched observation dict."""
    return {key: value[rows] for key, value in obs.items()}


class EnvMemory:
    """What a policy remembers of each env between ``act(obs, reset_mask, env_ids)`` calls: one
    array a field, indexed by env id, each row starting at the field's start value.

    ``EnvMemory(step=np.int64(0))`` keeps one int per env; ``memory[name]`` is the array.
    ``rows(batch, reset_mask, env_ids)`` returns the env ids of this call's rows (``env_ids``, or
    all ``batch`` rows when None) and which rows start afresh: envs never seen before and rows
    flagged in ``reset_mask`` (new episodes); their fields are set back to the start values. A call
    without ``env_ids`` whose batch is not the number of envs the memory holds starts every env
    afresh (a new evaluation)."""

    def __init__(self, **start: Any):
        self.start = {name: np.asarray(value) for name, value in start.items()}
        self.fields = {
            name: np.zeros((0, *value.shape), dtype=value.dtype)
            for name, value in self.start.items()
        }
        self.seen = np.zeros(0, dtype=bool)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]

    def rows(
        self, batch: int, reset_mask: np.ndarray | None = None, env_ids: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if env_ids is None and batch != len(self.seen):
            self.seen = self.seen[:0]
        rows = np.arange(batch) if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        if rows.size and rows.max() >= len(self.seen):
            size = int(rows.max()) + 1
            self.seen = np.concatenate([self.seen, np.zeros(size - len(self.seen), dtype=bool)])
            for name, value in self.fields.items():
                grown = np.empty((size, *value.shape[1:]), dtype=value.dtype)
                grown[: len(value)] = value[:size]
                grown[len(value) :] = self.start[name]
                self.fields[name] = grown
        fresh = ~self.seen[rows]
        if reset_mask is not None:
            fresh |= np.asarray(reset_mask, dtype=bool)
        for name, value in self.fields.items():
            value[rows[fresh]] = self.start[name]
        self.seen[rows] = True
        return rows, fresh


# The pixel agents' observation: grey frames, stacked per env.
GREY = np.array([77, 150, 29], dtype=np.uint16)  # ITU-R 601 luma weights, out of 256


def grey(pov: np.ndarray) -> np.ndarray:
    """(..., 64, 64, 3) uint8 RGB -> (..., 64, 64) uint8 luma."""
    # uint16 (at most 255 * 256), channel by channel: cheaper than a sum over the last axis
    luma = pov[..., 0] * GREY[0]
    luma += pov[..., 1] * GREY[1]
    luma += pov[..., 2] * GREY[2]
    return (luma >> 8).astype(np.uint8)


class FrameStack:
    """The last ``k`` grey frames of each env of a batch (an ``EnvMemory``). ``push`` takes the
    frames of the envs ``env_ids`` (all rows when None: a batch of another size starts afresh);
    rows that start afresh (new episodes, envs never pushed before) are filled with their first
    frame, as at the start."""

    def __init__(self, k: int):
        self.k = k
        self.memory = EnvMemory(frames=np.zeros((k, 64, 64), dtype=np.uint8))

    def push(
        self,
        pov: np.ndarray,
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        frame = grey(np.asarray(pov))
        if self.k == 1:  # nothing to remember
            return frame[:, None]
        rows, fresh = self.memory.rows(len(frame), reset_mask, env_ids)
        frames = self.memory["frames"]
        stack = np.concatenate([frames[rows, 1:], frame[:, None]], axis=1)
        stack[fresh] = frame[fresh, None]
        frames[rows] = stack
        return stack


class RolloutStep(NamedTuple):
    """One env step of ``play_first_episodes``, for all B envs of the batch."""

    obs: dict[str, np.ndarray]  # what the policy acted on
    info: dict[str, Any]  # the env's info about ``obs`` (the reset's, then the last step's)
    # (B, 64) the actions taken (zeros where not live); one array, overwritten at every step
    action: np.ndarray
    reward: np.ndarray  # (B,) what the step paid
    ended: np.ndarray  # (B,) terminated | truncated: step_info["final_obs"] holds the last obs
    terminated: np.ndarray  # (B,) the episode ended by itself, not at the step limit
    # (B,) the envs that acted; clear entries to stop an env early. One array, updated in place
    # after every step: a caller that keeps steps must copy it.
    live: np.ndarray
    step_info: dict[str, Any]  # the step's info


def play_first_episodes(
    policy: Any, envs: gymnasium.vector.VectorEnv, seed: int, max_steps: int
) -> Iterator[RolloutStep]:
    """The one evaluation rollout: play the first episode of every env of ``envs`` (env i on the
    world of ``seed + i``), yielding a ``RolloutStep`` after each step, at most ``max_steps`` steps.

    ``policy.act(obs, reset_mask, env_ids)`` is called only for the envs still in their first
    episode, with their rows of the observation: a finished episode leaves the batch and costs no
    network pass (its env goes on stepping a no-op vector, ignored). A policy that also reads the
    rewards (a gated or pinned Hierarchy) has ``observe_reward(reward, env_ids)``,
    called with those rows' rewards after every step. The caller may clear entries of the step's
    ``live`` to stop an env early (its goal reached)."""
    observe_reward = getattr(policy, "observe_reward", None)
    obs, info = envs.reset(seed=seed)
    live = np.ones(envs.num_envs, dtype=bool)
    reset_mask = np.ones(envs.num_envs, dtype=bool)
    action = np.zeros((envs.num_envs, 64), dtype=np.float32)
    with cli.progress(max_steps, f"{envs.num_envs} episodes", unit="step") as bar:
        for _ in range(max_steps):
            rows = np.flatnonzero(live)
            if rows.size == 0:
                return
            action[:] = 0.0
            action[rows] = policy.act(take_rows(obs, rows), reset_mask[rows], rows)
            next_obs, reward, terminated, truncated, step_info = envs.step({"vector": action})
            if observe_reward is not None:
                observe_reward(reward[rows], rows)
            ended = terminated | truncated
            yield RolloutStep(obs, info, action, reward, ended, terminated, live, step_info)
            live &= ~ended
            obs, info, reset_mask = next_obs, step_info, ended
            bar.update()


def goal_success_rates(
    policy: Any,
    envs: gymnasium.vector.VectorEnv,
    seed: int,
    max_steps: int,
    goals: dict[str, tuple[int, int]],
) -> dict[str, Any]:
    """Conditional success rates of one component: the first episode of each env of ``envs``
    (``play_first_episodes``), until every goal is reached or the episode ends. A goal ``name:
    (reward_bit, count)`` is reached once ``count`` of the episode's steps were paid rewards that
    include ``reward_bit`` (a sparse env pays an item's bit its first time, a dense env every
    time). Per goal: the share of episodes that reached it, the mean steps to it, and the mean
    times it was paid."""
    start = time.time()
    episodes = envs.num_envs
    hits = np.zeros((episodes, len(goals)), dtype=np.int64)
    steps_to_goal = np.full((episodes, len(goals)), np.nan)
    bits = np.array([bit for bit, _ in goals.values()], dtype=np.int64)
    counts = np.array([count for _, count in goals.values()], dtype=np.int64)
    env_steps = batched_steps = 0  # bench.py's counts: the episodes' steps, the batch's steps
    for t, step in enumerate(play_first_episodes(policy, envs, seed, max_steps), 1):
        live = step.live
        env_steps, batched_steps = env_steps + int(live.sum()), t
        hits += live[:, None] & ((np.rint(step.reward).astype(np.int64)[:, None] & bits) > 0)
        reached = live[:, None] & (hits >= counts) & np.isnan(steps_to_goal)
        steps_to_goal[reached] = t
        live &= np.isnan(steps_to_goal).any(axis=1)  # every goal reached: leave the batch
    result: dict[str, Any] = {}
    for i, name in enumerate(goals):
        success = ~np.isnan(steps_to_goal[:, i])
        result[name] = {
            "success_rate": float(success.mean()),
            "mean_steps_to_success": float(np.nanmean(steps_to_goal[success, i]))
            if success.any()
            else float("nan"),
            "mean_paid": float(hits[:, i].mean()),
        }
    return {
        **result,
        "episodes": episodes,
        "max_steps": max_steps,
        "env_steps": env_steps,
        "batched_steps": batched_steps,
        "wall_seconds": time.time() - start,
    }


def make_eval_envs(
    env_kwargs: dict[str, Any],
    num_envs: int,
    start_inventory: dict[str, int],
    start_equipped: str | None,
    max_steps: int,
    env_id: str = ENV_ID,
) -> gymnasium.vector.VectorEnv:
    """The batched ObtainDiamond env ``env_id`` (sparse rewards by default) matching the demos'
    obfuscation, from a phase's start."""
    return mineworld.make_data_vec_env(
        env_id,
        num_envs,
        env_kwargs,
        max_episode_steps=max_steps,
        start_inventory=start_inventory,
        start_equipped=start_equipped,
    )


def crafting_success_rate(
    policy: Any,
    env_kwargs: dict[str, Any],
    start_inventory: dict[str, int],
    start_equipped: str | None,
    episodes: int,
    max_steps: int,
    seed: int,
    goal_reward: int,
    goal_count: int = 1,
) -> dict[str, float]:
    """Conditional success rate of a crafting agent: ``episodes`` vectorized episodes of the sparse
    ObtainDiamond env from ``start_inventory``; an episode succeeds once ``goal_count`` of its
    steps' sparse rewards include the ``goal_reward`` bit (the item's first time) within
    ``max_steps`` steps."""
    envs = make_eval_envs(env_kwargs, episodes, start_inventory, start_equipped, max_steps)
    rates = goal_success_rates(policy, envs, seed, max_steps, {"goal": (goal_reward, goal_count)})
    envs.close()
    goal = rates.pop("goal")
    return {"success_rate": goal["success_rate"], **rates, **goal}
