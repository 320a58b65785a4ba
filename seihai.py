"""Shared SEIHAI data helpers (paper: Method, "The Scheduler" and "Action Discretization").

Only what several component scripts need, and no learning algorithm:

* phase division points of a demonstration from its rewards (the scheduler's labels, and which
  transitions each agent and each action codebook is built from), with the log and stone thresholds
  learned from the demos;
* the demos joined with their phase labels, as flat transition arrays;
* codebook and artifact I/O: every file records what made it and loaders refuse a mismatch; writes
  are atomic;
* the run metrics every script streams while it runs (``MetricsWriter``: CleanRL's ``add_scalar``).

Rewards, the obfuscated vectors and their changes are what an agent may see; nothing here decodes
the obfuscation or reads a raw inventory. The reward values are MineRL's published table.
"""

from __future__ import annotations

import argparse
import atexit
import hashlib
import itertools
import json
import math
import os
import platform
import random
import subprocess
import sys
import time
import zipfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium
import numpy as np
import torch

import mineworld.data  # also registers the mineworld envs
from mineworld import cli
from mineworld.data import atomic_write
from mineworld.items import REWARD_VALUES

# The paper's five phases, then two past the paper: smelting and crafting the iron
# pickaxe once the learned iron threshold of iron ore is held, and the diamond search once the iron
# pickaxe is made. Dividing a demo without an iron threshold gives the paper's five (RandomSearch to
# the end).
PAPER_PHASES = ("ChopTree", "CraftWoodenPickaxe", "DigStone", "CraftStonePickaxe", "RandomSearch")
PHASES = PAPER_PHASES + ("CraftIronPickaxe", "SearchDiamond")
CHOP_TREE, CRAFT_WOODEN, DIG_STONE, CRAFT_STONE, RANDOM_SEARCH, CRAFT_IRON, SEARCH_DIAMOND = range(
    len(PHASES)
)

OBTAIN_DIAMOND = "MineRLObtainDiamondVectorObf-v0"
OBTAIN_DIAMOND_DENSE = "MineRLObtainDiamondDenseVectorObf-v0"
TREECHOP = "MineRLTreechopVectorObf-v0"
ENV_ID = "mineworld/ObtainDiamondVectorObf-v0"  # the online counterpart of the ObtainDiamond demos

# 1: the only odd reward, so a step's dense reward is odd exactly when a log came in
LOG = REWARD_VALUES["log"]
WOODEN_PICKAXE = REWARD_VALUES["wooden_pickaxe"]  # 8
COBBLESTONE = REWARD_VALUES["cobblestone"]  # 16
# 32, shared with the furnace: the phase needs both, in any order
STONE_TOOL = REWARD_VALUES["stone_pickaxe"]
IRON_ORE = REWARD_VALUES["iron_ore"]  # 64
IRON_INGOT = REWARD_VALUES["iron_ingot"]  # 128
IRON_PICKAXE = REWARD_VALUES["iron_pickaxe"]  # 256
DIAMOND = REWARD_VALUES["diamond"]  # 1024
assert REWARD_VALUES["furnace"] == STONE_TOOL

# Evaluation worlds: env i of an evaluation plays the world seeded ``TUNING_WORLDS + i`` or
# ``REPORTING_WORLDS + i``. Every default, flag value and ablation is chosen on the tuning worlds;
# the reporting worlds are development worlds too now; headline figures come from sweep_keys.py's
# report protocol (fresh keys and worlds).
# Training envs use small seeds (--seed + i).
EVAL_WORLDS = {"tuning": 1_000_000, "reporting": 2_000_000}
# The hierarchy's own training episodes (run_hierarchy.record_endings, for shield.py): training
# seed s plays the worlds HIERARCHY_TRAINING_WORLDS + 10_000 * s + i, apart from both evaluation
# ranges.
HIERARCHY_TRAINING_WORLDS = 3_000_000


def eval_seed(text: str) -> int:
    """argparse type of ``--eval-seed``: ``tuning``, ``reporting`` or a world seed (an int)."""
    if text in EVAL_WORLDS:
        return EVAL_WORLDS[text]
    try:
        return cli.seed(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not 'tuning', 'reporting' or a world seed (an integer in [0, "
            f"{cli.MAX_SEED}])"
        ) from None


# the obfuscated state is a deterministic function of the inventory: equal or changed
CHANGE_TOLERANCE = 1e-6
DEFAULT_CODEBOOKS = "artifacts/codebooks.npz"


# -------------------------------------------------------------------------------- command line
def torch_device(text: str) -> str:
    """argparse type of ``--device``: a device torch knows and this machine has (``cpu``, ``cuda``,
    ``cuda:1``)."""
    try:
        device = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a torch device (cpu, cuda, cuda:N, mps)"
        ) from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise argparse.ArgumentTypeError(f"{text!r}: this torch has no CUDA device (use cpu)")
    return text


def add_run_flags(
    parser: argparse.ArgumentParser,
    script: str,
    out: str | None,
    seeds: str,
    out_help: str = "where to write the agent",
    codebooks: bool = True,
) -> None:
    """The flags every component script opens with: ``--data-dir``, ``--codebooks`` (unless
    ``codebooks`` is False), ``--out`` (default ``out``), ``--seed`` (``seeds`` says what it seeds)
    and ``--run-name`` (default ``<script>__<seed>__...``)."""
    parser.add_argument(
        "--data-dir", type=str, default="data", help="dataset root (python -m mineworld.demos)"
    )
    if codebooks:
        parser.add_argument(
            "--codebooks",
            type=str,
            default=DEFAULT_CODEBOOKS,
            help="codebooks written by discretize.py (actions and the learned thresholds)",
        )
    parser.add_argument(
        "--out",
        type=cli.output_file,
        default=out,
        help=out_help,
    )
    parser.add_argument("--seed", type=cli.seed, default=1, help=f"seed of {seeds}")
    parser.add_argument(
        "--run-name",
        type=cli.run_name,
        default=None,
        help=f"metrics go to runs/<run_name>/ (default: {script}__<seed>__<time>__<pid>-<n>)",
    )


def add_eval_flags(
    parser: argparse.ArgumentParser,
    episodes: int,
    max_steps: int | None,
    what: str = "online evaluation episodes",
) -> None:
    """``--eval-episodes`` (``what``; 0 skips the evaluation), ``--eval-seed`` and, unless
    ``max_steps`` is None, ``--eval-max-steps``."""
    parser.add_argument(
        "--eval-episodes", type=cli.nonnegative_int, default=episodes, help=f"{what} (0: skip)"
    )
    parser.add_argument(
        "--eval-seed",
        type=eval_seed,
        default="tuning",
        help="evaluation worlds: tuning (every choice is made there), reporting or an integer "
        "world seed (env i plays eval-seed + i)",
    )
    if max_steps is not None:
        parser.add_argument(
            "--eval-max-steps",
            type=cli.positive_int,
            default=max_steps,
            help="step budget of each evaluation episode",
        )


def add_compute_flags(parser: argparse.ArgumentParser, threads: bool = False) -> None:
    """``--device`` and, for scripts whose training is torch-bound, ``--threads``."""
    if threads:
        parser.add_argument("--threads", type=cli.positive_int, default=2, help="torch CPU threads")
    parser.add_argument("--device", type=torch_device, default="cpu", help="torch device")


_RUNS = itertools.count()


def default_run_name(script: str, seed: int) -> str:
    """``<script>__<seed>__<unix time>`` as CleanRL names runs, plus the process id and a
    per-process count, so two runs started in the same second (in one process or several) never
    share ``runs/<run_name>/``."""
    return f"{script}__{seed}__{int(time.time())}__{os.getpid()}-{next(_RUNS)}"


# -------------------------------------------------------------------------------- reward events
@dataclass(frozen=True)
class RewardEvents:
    """Per-step events of one demonstration, read off its sparse and dense rewards (each (N,)
    ints)."""

    logs: np.ndarray  # logs collected at step t (dense reward odd)
    wooden_pickaxe: np.ndarray  # the first wooden pickaxe (sparse value 8)
    # cobblestones collected (dense value 16, once a wooden pickaxe is held)
    cobblestone: np.ndarray
    stone_tools: np.ndarray  # the first stone pickaxe or the first furnace (sparse value 32)
    iron_ore: np.ndarray  # the first iron ore (sparse value 64)
    iron_ores: np.ndarray  # iron ores collected at step t (the 64 bit of the dense reward)
    iron_ingot: np.ndarray  # the first iron ingot (sparse value 128)
    iron_pickaxe: np.ndarray  # the first iron pickaxe (sparse value 256)


def reward_events(dense: np.ndarray, sparse: np.ndarray) -> RewardEvents:
    """Decompose a demonstration's rewards into the events that divide it into phases.

    Sparse rewards pay each item's value once, the first time, and MineRL's values are powers of
    two, so a step's sparse reward is the sum of distinct bits (the two 32s, stone pickaxe and
    furnace, are both nearby-crafts and never share a step). Dense rewards pay value x count at
    every increase and give the counts: odd means a log (every other value is even); the 16 bit
    after the first wooden pickaxe is a cobblestone (a re-crafted batch of sticks is also 16 and
    would be counted as one: a known ambiguity), the 64 bit an iron ore (no other item pays 64 or a
    sum with that bit in one step of one action).
    """
    dense_int = np.rint(np.asarray(dense, dtype=np.float64)).astype(np.int64)
    sparse_int = np.rint(np.asarray(sparse, dtype=np.float64)).astype(np.int64)
    if dense_int.shape != sparse_int.shape or dense_int.ndim != 1:
        raise ValueError(
            f"dense {dense_int.shape} and sparse {sparse_int.shape} rewards must be equal 1-D "
            "arrays"
        )
    wooden_pickaxe = (sparse_int & WOODEN_PICKAXE) > 0
    has_pickaxe = np.cumsum(wooden_pickaxe) > 0
    # A pickaxe crafted at step t can mine only from step t+1 on.
    mining = np.concatenate([[False], has_pickaxe[:-1]])
    return RewardEvents(
        logs=(dense_int & LOG).astype(np.int64),
        wooden_pickaxe=wooden_pickaxe,
        cobblestone=(((dense_int & COBBLESTONE) > 0) & mining).astype(np.int64),
        stone_tools=(sparse_int & STONE_TOOL) > 0,
        iron_ore=(sparse_int & IRON_ORE) > 0,
        iron_ores=((dense_int & IRON_ORE) > 0).astype(np.int64),
        iron_ingot=(sparse_int & IRON_INGOT) > 0,
        iron_pickaxe=(sparse_int & IRON_PICKAXE) > 0,
    )


def _first_reached(cumulative: np.ndarray, target: float) -> int:
    """Observation index at which a per-step count's running total first reaches ``target`` (N+1:
    never). Observation i follows step i-1, so index 0 is the start and the total there is 0."""
    totals = np.concatenate([[0], np.cumsum(cumulative)])
    hit = np.flatnonzero(totals >= target)
    return int(hit[0]) if hit.size else len(totals)


def _stone_tools_done(events: RewardEvents) -> int:
    """Observation index where the stone pickaxe and the furnace are both made (or iron ore, which
    needs the stone pickaxe, came in first); N+1 if never."""
    both = _first_reached(events.stone_tools, 2)
    iron = _first_reached(events.iron_ore, 1)
    return min(both, iron)


def division_points(
    dense: np.ndarray,
    sparse: np.ndarray,
    log_threshold: int,
    stone_threshold: int,
    iron_threshold: int | None = None,
) -> np.ndarray:
    """Observation indices where the phases after the first begin: (4,) for the paper's five phases,
    (6,) with an ``iron_threshold`` (CraftWoodenPickaxe, DigStone, CraftStonePickaxe, RandomSearch,
    CraftIronPickaxe, SearchDiamond).

    ChopTree lasts until ``log_threshold`` logs have been collected, CraftWoodenPickaxe until the
    wooden pickaxe is made, DigStone until ``stone_threshold`` cobblestones have been collected,
    CraftStonePickaxe until the stone pickaxe and the furnace are made, RandomSearch to the end or,
    with an iron threshold, until that many iron ores have been collected, CraftIronPickaxe until
    the iron pickaxe is made, SearchDiamond to the end. Points never reached are N+1 and the points
    are non-decreasing (a phase never starts before the previous one), e.g. logs beyond the
    threshold collected while crafting stay in CraftWoodenPickaxe."""
    events = reward_events(dense, sparse)
    points = [
        _first_reached(events.logs, log_threshold),
        _first_reached(events.wooden_pickaxe, 1),
        _first_reached(events.cobblestone, stone_threshold),
        _stone_tools_done(events),
    ]
    if iron_threshold is not None:
        points += [
            _first_reached(events.iron_ores, iron_threshold),
            _first_reached(events.iron_pickaxe, 1),
        ]
    return np.maximum.accumulate(np.array(points, dtype=np.int64))


# The sparse rewards (value, times paid) that mark each later phase's division point, read online:
# the first log, the wooden pickaxe, the first cobblestone, both stone tools (the pickaxe and the
# furnace pay the same value), the first iron ore, the iron pickaxe. A necessary condition of each
# point (the thresholds' counts are not in the sparse stream). Past the paper, run_hierarchy's
# gated hierarchies never let the scheduler pick a phase whose event the episode has not paid,
# unless the env has spent the demos' patience (phase_patience) in the phase before it.
PHASE_GATES = (
    (LOG, 1),
    (WOODEN_PICKAXE, 1),
    (COBBLESTONE, 1),
    (STONE_TOOL, 2),
    (IRON_ORE, 1),
    (IRON_PICKAXE, 1),
)


def phase_labels(points: np.ndarray, n_observations: int) -> np.ndarray:
    """(n_observations,) phase index of each observation given its trajectory's division points."""
    return np.searchsorted(np.asarray(points), np.arange(n_observations), side="right").astype(
        np.int64
    )


@dataclass(frozen=True)
class Thresholds:
    """The footnote's minimums learned from the demos, and how many demos each was learned from."""

    log_threshold: int
    stone_threshold: int
    log_support: int
    stone_support: int
    source: str  # "stone_tools" (the paper's definition) or a named fallback
    iron_threshold: int = 1  # past the paper: iron ores held when the smelting and crafting begin
    # demos it was learned from (0: none made an iron pickaxe, so the paper's first ore)
    iron_support: int = 0


def learn_iron_threshold(rewards: list[tuple[np.ndarray, np.ndarray]]) -> tuple[int, int]:
    """(iron threshold, demos it was learned from): the fewest iron ores any demo had collected when
    it made the iron pickaxe, as the stone threshold is the fewest cobblestones by the stone tools.
    Where no demo made one, (1, 0): the first iron ore, where the paper's RandomSearch turns fully
    random."""
    at_pickaxe = []
    for dense, sparse in rewards:
        events = reward_events(dense, sparse)
        made = _first_reached(events.iron_pickaxe, 1)
        if made <= len(events.iron_pickaxe):
            at_pickaxe.append(int(np.concatenate([[0], np.cumsum(events.iron_ores)])[made]))
    return (min(at_pickaxe), len(at_pickaxe)) if at_pickaxe else (1, 0)


def learn_thresholds(rewards: list[tuple[np.ndarray, np.ndarray]]) -> Thresholds:
    """Learn the thresholds from (dense, sparse) reward pairs of ObtainDiamond demos.

    The log threshold is the fewest logs any demo collected before it had made the stone pickaxe and
    the furnace, the stone threshold the fewest cobblestones (collected with the wooden pickaxe) by
    then. Where no demo got that far (tiny datasets), the log threshold falls back to the fewest
    logs before the wooden pickaxe and the stone threshold to the fewest cobblestones before the
    first stone tool; with no demo that far either, a ValueError says so. The iron threshold:
    ``learn_iron_threshold``."""
    logs_done, cobble_done, logs_wooden, cobble_first = [], [], [], []
    for dense, sparse in rewards:
        events = reward_events(dense, sparse)
        logs_total = np.concatenate([[0], np.cumsum(events.logs)])
        cobble_total = np.concatenate([[0], np.cumsum(events.cobblestone)])
        done = _first_reached(events.stone_tools, 2)
        if done < len(logs_total):
            logs_done.append(logs_total[done])
            cobble_done.append(cobble_total[done])
        wooden = _first_reached(events.wooden_pickaxe, 1)
        if wooden < len(logs_total):
            logs_wooden.append(logs_total[wooden])
        first_tool = _first_reached(events.stone_tools, 1)
        if first_tool < len(logs_total):
            cobble_first.append(cobble_total[first_tool])
    iron = learn_iron_threshold(rewards)
    if logs_done:
        return Thresholds(
            int(min(logs_done)),
            int(min(cobble_done)),
            len(logs_done),
            len(cobble_done),
            "stone_tools",
            *iron,
        )
    if logs_wooden and cobble_first:
        return Thresholds(
            int(min(logs_wooden)),
            int(min(cobble_first)),
            len(logs_wooden),
            len(cobble_first),
            "fallback: wooden pickaxe / first stone tool",
            *iron,
        )
    raise ValueError(
        f"none of the {len(rewards)} demos made a wooden pickaxe and a stone tool, so the log and "
        "stone thresholds cannot be learned; make a larger dataset"
    )


# -------------------------------------------------------------------------------- the demos
@dataclass
class PhasedTransitions:
    """ObtainDiamond demo transitions, flat over trajectories, each with its phase and whether it
    changed the (obfuscated) inventory vector. ``names[trajectory[i]]`` names transition i's
    demo."""

    obs_vector: np.ndarray  # (T, 64) float32
    action_vector: np.ndarray  # (T, 64) float32
    next_obs_vector: np.ndarray  # (T, 64) float32
    trajectory: np.ndarray  # (T,) int
    step: np.ndarray  # (T,) int
    phase: np.ndarray  # (T,) int, index into PHASES
    changed: np.ndarray  # (T,) bool, obs vector at t+1 differs from t
    names: list[str]
    points: dict[str, list[int]]  # each demo's division points


def _phase_quantiles(
    data: PhasedTransitions,
    n_phases: int,
    quantile: float,
    measure: Callable[[np.ndarray], int],
    at_least: int = 0,
) -> np.ndarray:
    """(n_phases,) the ``quantile``, over the demos that reach each phase, of ``measure`` of that
    demo's steps in the phase (given their ``changed`` flags, in order), rounded up and at least
    ``at_least``; the int64 maximum for a phase no demo reaches."""
    quantiles = np.full(n_phases, np.iinfo(np.int64).max, dtype=np.int64)
    for phase in range(n_phases):
        mine = np.flatnonzero(data.phase == phase)
        if not mine.size:
            continue
        mine = mine[np.argsort(data.trajectory[mine], kind="stable")]  # each demo's steps in order
        starts = np.flatnonzero(np.diff(data.trajectory[mine])) + 1
        values = [measure(changed) for changed in np.split(data.changed[mine], starts)]
        quantiles[phase] = max(at_least, int(np.ceil(np.quantile(values, quantile))))
    return quantiles


def _longest_unchanged_run(changed: np.ndarray) -> int:
    """The most consecutive steps without an observation vector change."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], (~changed).astype(np.int8), [0]])))
    return int((edges[1::2] - edges[::2]).max(initial=0))


def phase_patience(data: PhasedTransitions, n_phases: int, quantile: float) -> np.ndarray:
    """(n_phases,) steps: the ``quantile`` of each phase's length over the demos that have it (the
    demos' pace, learned like the thresholds). run_hierarchy's gate lets an env that has spent this
    long in a phase move on without the phase's reward event; a phase no demo reaches gets no
    patience (the int64 maximum: only its event opens the gate)."""
    return _phase_quantiles(data, n_phases, quantile, len)


def phase_changes(data: PhasedTransitions, n_phases: int, quantile: float) -> np.ndarray:
    """(n_phases,) the ``quantile`` of how many times the observation vector changed in each phase,
    over the demos that have it: how much a phase's agent gathers or crafts before the demos move
    on (ChopTree: about the log threshold's logs). A phase no demo reaches gets the int64
    maximum."""
    return _phase_quantiles(data, n_phases, quantile, lambda changed: int(changed.sum()), 1)


def phase_stalls(data: PhasedTransitions, n_phases: int, quantile: float) -> np.ndarray:
    """(n_phases,) the ``quantile`` over the demos of each phase's longest run of steps without an
    observation vector change: how long a demonstrator goes on in a phase without gathering or
    crafting anything. A phase no demo reaches gets the int64 maximum."""
    return _phase_quantiles(data, n_phases, quantile, _longest_unchanged_run, 1)


def inventory_changed(obs_vector: np.ndarray, next_obs_vector: np.ndarray) -> np.ndarray:
    """(T,) whether the observation vector changed between t and t+1 (the paper's inventory-changing
    set)."""
    return (
        np.abs(np.asarray(next_obs_vector) - np.asarray(obs_vector)).max(axis=1) > CHANGE_TOLERANCE
    )


def _group_rewards(transitions: dict[str, np.ndarray], n_trajectories: int) -> list[np.ndarray]:
    order = np.lexsort((transitions["step"], transitions["trajectory"]))
    trajectory, reward = transitions["trajectory"][order], transitions["reward"][order]
    bounds = np.searchsorted(trajectory, np.arange(n_trajectories + 1))
    return [reward[bounds[i] : bounds[i + 1]] for i in range(n_trajectories)]


@dataclass
class Demos:
    """The ObtainDiamond demos (sparse and dense joined), their learned thresholds and
    provenance; ``pipe`` reads their povs (``pipe.load_trajectory(name).pov``)."""

    transitions: dict[str, np.ndarray]
    dense_rewards: list[np.ndarray]
    sparse_rewards: list[np.ndarray]
    names: list[str]
    env_kwargs: dict[str, Any]
    fingerprint: str
    pipe: mineworld.data.DataPipeline


def load_demos(data_dir: str | None) -> Demos:
    """Load the ObtainDiamond demos with both reward streams. The sparse and dense datasets hold the
    same trajectories; this checks that they do (names and observations) before joining them."""
    sparse_pipe = mineworld.data.make(OBTAIN_DIAMOND, data_dir=data_dir)
    dense_pipe = mineworld.data.make(OBTAIN_DIAMOND_DENSE, data_dir=data_dir)
    names = list(sparse_pipe.get_trajectory_names())
    if names != list(dense_pipe.get_trajectory_names()):
        raise ValueError(
            f"{OBTAIN_DIAMOND} and {OBTAIN_DIAMOND_DENSE} under {data_dir} hold different "
            "trajectories; regenerate the dataset"
        )
    if not names:
        raise ValueError(f"no {OBTAIN_DIAMOND} demos under {data_dir}")
    sparse_tr = sparse_pipe.transitions()
    dense_tr = dense_pipe.transitions()
    for pipe, tr in ((sparse_pipe, sparse_tr), (dense_pipe, dense_tr)):
        _check_item_rewards(pipe, tr, names)
    for key in ("trajectory", "step", "obs_vector"):
        if not np.array_equal(sparse_tr[key], dense_tr[key]):
            raise ValueError(f"sparse and dense demos differ in {key!r}; regenerate the dataset")
    env_kwargs = dict(sparse_pipe.env_kwargs)
    return Demos(
        transitions=sparse_tr,
        dense_rewards=_group_rewards(dense_tr, len(names)),
        sparse_rewards=_group_rewards(sparse_tr, len(names)),
        names=names,
        env_kwargs=env_kwargs,
        fingerprint=_fingerprint(sparse_pipe, dense_pipe),
        pipe=sparse_pipe,
    )


def _check_item_rewards(
    pipe: mineworld.data.DataPipeline, transitions: dict[str, np.ndarray], names: list[str]
) -> None:
    """The phases are read off MineRL's item values, so every reward must be a whole number >= 0."""
    reward = transitions["reward"]
    bad = np.flatnonzero((reward < 0) | (reward != np.rint(reward)))
    if bad.size:
        row = bad[0]
        path = os.path.join(
            pipe.data_dir, names[transitions["trajectory"][row]], mineworld.data.NPZ_FILE
        )
        raise mineworld.data.DatasetError(
            f"{path}: reward {float(reward[row])} at step {transitions['step'][row]} is not a "
            f"whole number >= 0 (MineRL's rewards are sums of item values; {bad.size} such steps); "
            "regenerate the dataset"
        )


def _fingerprint(
    sparse_pipe: mineworld.data.DataPipeline, dense_pipe: mineworld.data.DataPipeline
) -> str:
    return hash_strings([sparse_pipe.fingerprint(), dense_pipe.fingerprint()])


def demos_fingerprint(data_dir: str | None) -> str:
    """The fingerprint ``load_demos(data_dir).fingerprint`` has, without loading the demos."""
    return _fingerprint(
        mineworld.data.make(OBTAIN_DIAMOND, data_dir=data_dir),
        mineworld.data.make(OBTAIN_DIAMOND_DENSE, data_dir=data_dir),
    )


def phased_transitions(
    demos: Demos, log_threshold: int, stone_threshold: int, iron_threshold: int | None = None
) -> PhasedTransitions:
    """Label every demo transition with the phase of its observation t: one of the paper's five, or
    of all seven ``PHASES`` with an ``iron_threshold`` (see division_points)."""
    tr = demos.transitions
    phase = np.zeros(len(tr["step"]), dtype=np.int64)
    points = {}
    for i, name in enumerate(demos.names):
        where = np.flatnonzero(tr["trajectory"] == i)
        traj_points = division_points(
            demos.dense_rewards[i],
            demos.sparse_rewards[i],
            log_threshold,
            stone_threshold,
            iron_threshold,
        )
        points[name] = traj_points.tolist()
        phase[where] = phase_labels(traj_points, len(demos.dense_rewards[i]))[tr["step"][where]]
    return PhasedTransitions(
        obs_vector=np.asarray(tr["obs_vector"], dtype=np.float32),
        action_vector=np.asarray(tr["action_vector"], dtype=np.float32),
        next_obs_vector=np.asarray(tr["next_obs_vector"], dtype=np.float32),
        trajectory=np.asarray(tr["trajectory"], dtype=np.int64),
        step=np.asarray(tr["step"], dtype=np.int64),
        phase=phase,
        changed=inventory_changed(tr["obs_vector"], tr["next_obs_vector"]),
        names=demos.names,
        points=points,
    )


def split_trajectories(n_trajectories: int, validation_fraction: float, seed: int) -> np.ndarray:
    """(n,) bool, True for validation demos: whole demos are held out, so validation states are
    unseen."""
    rng = np.random.default_rng(seed)
    n_val = int(round(validation_fraction * n_trajectories))
    n_val = min(max(n_val, 1 if n_trajectories > 1 else 0), n_trajectories - 1)
    is_val = np.zeros(n_trajectories, dtype=bool)
    is_val[rng.permutation(n_trajectories)[:n_val]] = True
    return is_val


# -------------------------------------------------------------------------------- online evaluation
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
    # uint16 (at most 255 * 256), channel by channel: 10x a sum over the last axis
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
    rewards (run_hierarchy's gated or pinned hierarchies) has ``observe_reward(reward, env_ids)``,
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


# -------------------------------------------------------------------------------- provenance
def hash_strings(parts: list[str]) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def hash_arrays(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for key in sorted(arrays):
        value = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}:{value.dtype}:{value.shape}".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()[:16]


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (the CPU kernels used here are deterministic: same seed, same
    result)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class ArtifactMismatchError(ValueError):
    """An artifact was made from other data, another obfuscation key or other codebooks than
    expected."""


class CorruptArtifactError(ArtifactMismatchError):
    """An artifact file that cannot be read as one (empty, truncated, garbage, damaged): a mismatch
    with anything, so whatever rebuilds a mismatched artifact rebuilds it too."""


def _brief(error: BaseException) -> str:
    """A library's error as ``Type: first sentence`` (torch's run to a paragraph)."""
    return f"{type(error).__name__}: {str(error).split('. ')[0][:160]}"


def check_provenance(meta: dict[str, Any], expect: dict[str, Any] | None, path: str | Path) -> None:
    """Refuse ``meta`` unless it agrees with every key of ``expect``, naming each disagreement."""
    wrong = [
        f"{key}: the file has {meta.get(key)!r}, expected {value!r}"
        for key, value in (expect or {}).items()
        if meta.get(key) != value
    ]
    if wrong:
        raise ArtifactMismatchError(
            f"{path} was made for something else ({'; '.join(wrong)}); rebuild it with "
            f"the script that made it ({meta.get('script', 'unknown')})"
        )


def write_json(path: str | Path, value: Any) -> None:
    atomic_write(
        path, lambda tmp: Path(tmp).write_text(json.dumps(value, indent=2, sort_keys=True) + "\n")
    )


# -------------------------------------------------------------------------------- run metrics
METRICS_FILE = "metrics.jsonl"


class MetricsWriter:
    """CleanRL's ``writer.add_scalar(tag, value, global_step)`` into ``run_dir``
    (``runs/<run_name>``).

    Every scalar is appended to ``metrics.jsonl`` as one line, flushed at once, so an interrupted
    run leaves a readable curve up to its last step; where ``tensorboard`` is installed
    (requirements-viz.txt) the same scalars also go to TensorBoard event files in the same directory
    (``tensorboard --logdir runs``). Each run first appends a header line holding its ``config``
    (the flags); a rerun into the same directory appends after it, and ``read_metrics`` returns the
    last run's scalars. Closed at exit if not before."""

    def __init__(self, run_dir: str | Path, config: dict[str, Any] | None = None):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.lines = open(self.run_dir / METRICS_FILE, "a", encoding="utf-8")
        self._append({"run_start": time.time(), "config": config or {}})
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is an optional extra; the JSONL file is always written
            self.tensorboard = None
        else:
            self.tensorboard = SummaryWriter(str(self.run_dir), flush_secs=10)
            if config:
                rows = "\n".join(f"|{key}|{value}|" for key, value in config.items())
                self.tensorboard.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}")
        atexit.register(self.close)

    def _append(self, record: dict[str, Any]) -> None:
        self.lines.write(json.dumps(record, default=str) + "\n")
        self.lines.flush()

    def add_scalar(self, tag: str, value: float, global_step: int) -> None:
        value = float(value)
        self._append(
            {
                "tag": tag,
                "value": value if math.isfinite(value) else None,
                "step": int(global_step),
                "wall_time": time.time(),
            }
        )
        if self.tensorboard is not None:
            self.tensorboard.add_scalar(tag, value, int(global_step))

    def close(self) -> None:
        if not self.lines.closed:
            self.lines.close()
        if self.tensorboard is not None:
            self.tensorboard.close()
        atexit.unregister(self.close)


def read_metrics(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Tag -> (steps, values) of the last run in a ``metrics.jsonl`` (or the run directory holding
    it); a value logged as null (not finite) reads as NaN. A half-written last line (a run killed
    mid-write) is skipped; any other unreadable line raises a ValueError naming the file and
    line."""
    path = Path(path)
    path = path / METRICS_FILE if path.is_dir() else path
    if not path.exists():
        raise FileNotFoundError(
            f"{path} not found: the scripts write it under runs/<run_name>/ as they run"
        )
    lines = path.read_text(encoding="utf-8").splitlines()
    scalars: dict[str, list[tuple[int, float]]] = {}
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break
            raise ValueError(f"{path}:{number}: not a JSON line") from None
        if "run_start" in record:
            scalars = {}
        elif "tag" in record:
            value = record["value"]
            scalars.setdefault(record["tag"], []).append(
                (record["step"], math.nan if value is None else value)
            )
    return {
        tag: (
            np.array([s for s, _ in points], dtype=np.int64),
            np.array([v for _, v in points], dtype=np.float64),
        )
        for tag, points in scalars.items()
    }


# -------------------------------------------------------------------------------- codebooks
CODEBOOK_KEYS = ("discrete_actions", "craft_wooden_actions", "craft_stone_actions")


@dataclass(frozen=True)
class Codebooks:
    """The shared action codebooks: ``discrete_actions`` (60, 64), the first half the centroids of
    actions that leave the inventory vector unchanged (moving) and the second half of those that
    change it (chopping, digging); ``craft_wooden_actions`` and ``craft_stone_actions`` (K, 64) the
    crafting phases' actions."""

    discrete_actions: np.ndarray
    craft_wooden_actions: np.ndarray
    craft_stone_actions: np.ndarray
    meta: dict[str, Any]

    @property
    def fingerprint(self) -> str:
        return self.meta["codebook_fingerprint"]

    @property
    def flat_actions(self) -> np.ndarray:
        """(60 + K_wooden + K_stone, 64) every phase's actions in one set, crafting included: the
        action set of the flat baselines, which must be able to play the whole task without a
        scheduler."""
        return np.concatenate(
            [self.discrete_actions, self.craft_wooden_actions, self.craft_stone_actions]
        )

    @property
    def log_threshold(self) -> int:
        return int(self.meta["log_threshold"])

    @property
    def stone_threshold(self) -> int:
        return int(self.meta["stone_threshold"])

    @property
    def iron_threshold(self) -> int:
        """Past the paper: the iron ores the smelting and crafting phase starts with
        (learn_iron_threshold). Not part of the fingerprint, so the paper's five agents stay valid;
        the agents past the paper record it."""
        if "iron_threshold" not in self.meta:
            raise ArtifactMismatchError(
                "these codebooks record no iron threshold; rerun `python "
                "discretize.py` (the same data gives the same centroids and fingerprint, so no "
                "other artifact is rebuilt)"
            )
        return int(self.meta["iron_threshold"])


def save_codebooks(
    path: str | Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]
) -> Codebooks:
    """Save the codebooks with their metadata (JSON inside the npz); adds ``codebook_fingerprint``,
    a hash of the centroids and the thresholds, which every artifact built on them records."""
    missing = set(CODEBOOK_KEYS) - set(arrays)
    if missing:
        raise ValueError(f"codebooks need {sorted(missing)}")
    arrays = {k: np.asarray(arrays[k], dtype=np.float32) for k in CODEBOOK_KEYS}
    meta = dict(
        meta,
        codebook_fingerprint=hash_arrays(arrays)
        + hash_strings([str(meta.get("log_threshold")), str(meta.get("stone_threshold"))])[:8],
    )
    blob = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, meta_json=blob, **arrays)

    atomic_write(path, write)
    return Codebooks(**arrays, meta=meta)


def load_codebooks(
    path: str | Path = DEFAULT_CODEBOOKS, expect: dict[str, Any] | None = None
) -> Codebooks:
    """Load codebooks written by discretize.py, refusing them unless their metadata agrees with
    ``expect`` (e.g. ``{"obf_key": ..., "data_fingerprint": ...}``)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run `python discretize.py` first")
    try:
        with np.load(path) as f:
            meta = json.loads(f["meta_json"].tobytes().decode())
            arrays = {k: f[k] for k in CODEBOOK_KEYS}
        fingerprint = str(meta["codebook_fingerprint"])
    except (
        ValueError,
        EOFError,
        KeyError,
        TypeError,
        UnicodeDecodeError,
        zipfile.BadZipFile,
        zlib.error,
    ) as err:
        raise CorruptArtifactError(
            f"{path}: not readable as codebooks ({_brief(err)}); the file is damaged or not "
            f"discretize.py's: rebuild it with `python discretize.py`"
        ) from err
    if hash_arrays(arrays) != fingerprint[:16]:
        raise CorruptArtifactError(
            f"{path}: centroids do not match the recorded fingerprint (file damaged); rebuild "
            f"it with `python discretize.py`"
        )
    check_provenance(meta, expect, path)
    return Codebooks(**arrays, meta=meta)


def codebook_distances(actions: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """(N, K) squared Euclidean distance of each action vector to each codebook entry."""
    return (actions**2).sum(1, keepdims=True) - 2 * actions @ codebook.T + (codebook**2).sum(1)


def nearest_codebook_action(actions: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """(N,) index of each action vector's nearest codebook entry (Euclidean): its discrete
    action."""
    return codebook_distances(actions, codebook).argmin(axis=1)


def action_support(actions: np.ndarray, n_actions: int, min_share: float) -> np.ndarray:
    """(n_actions,) bool: the codebook actions that are at least ``min_share`` of the demo
    ``actions`` (codebook indices of one phase's steps). An agent acting only among them never takes
    a phase's foreign actions (crafting while digging, say) however its values rank them; 0 allows
    every action."""
    share = np.bincount(actions, minlength=n_actions) / max(1, len(actions))
    support = share >= min_share
    if not support.any():
        raise ValueError(
            f"no codebook action is {min_share} of the {len(actions)} demo steps; lower the share"
        )
    return support


class GreedyRetry:
    """The greedy choice of a crafting classifier, per env: its most likely action, and with
    ``retry``, while the env's observation vector stays unchanged (the last action failed: no
    station within reach, no room to place one), the next most likely each step, down the ranking
    and round again; any change, or a fresh env (``reset_mask``, a hand-over), starts again from the
    top. Without ``retry``, the argmax every step.

    ``caps`` (K,) (crafting_caps): an action whose step changed the observation vector that many
    times since the env was handed over is not chosen again, so a classifier that ranks a second
    crafting table first off the demos' inventories cannot spend the planks on it over and over.
    An env with every action capped gets the plain ranking."""

    def __init__(self, retry: bool, caps: np.ndarray | None = None):
        self.retry, self.caps = retry, caps
        # per env: the observation vector it last acted on, its steps since that changed, the
        # action it took, and with caps the uses of each action that changed the vector
        self.memory = EnvMemory(
            last_vector=np.zeros(64, np.float32),
            failed=np.int64(0),
            last_action=np.int64(-1),
            uses=np.zeros(0 if caps is None else len(caps), np.int64),
        )

    def choose(
        self,
        logits: torch.Tensor,
        vector: np.ndarray,
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        """(B,) action indices for the (B, K) ``logits`` of the observation vectors ``vector``."""
        memory, batch = self.memory, np.arange(len(vector))
        rows, fresh = memory.rows(len(vector), reset_mask, env_ids)
        changed = ~fresh & inventory_changed(memory["last_vector"][rows], vector)
        memory["last_vector"][rows] = vector
        ranking = torch.argsort(logits, dim=1, descending=True, stable=True).numpy()
        allowed = np.ones(ranking.shape, dtype=bool)
        if self.caps is not None:
            paid = changed & (memory["last_action"][rows] >= 0)
            memory["uses"][rows[paid], memory["last_action"][rows[paid]]] += 1
            allowed = memory["uses"][rows[:, None], ranking] < self.caps[ranking]
            allowed[~allowed.any(axis=1)] = True
            # the allowed actions first, each part in the classifier's order
            ranking = np.take_along_axis(ranking, np.argsort(~allowed, axis=1, stable=True), 1)
        rank = np.zeros(len(vector), dtype=np.int64)
        if self.retry:
            failed = np.where(~fresh & ~changed, memory["failed"][rows] + 1, 0)
            memory["failed"][rows] = failed
            rank = failed % allowed.sum(axis=1)
        choice = ranking[batch, rank]
        memory["last_action"][rows] = choice
        return choice


def crafting_caps(
    data: PhasedTransitions, phase: int, centroids: np.ndarray, quantile: float
) -> np.ndarray:
    """(K,) the ``quantile``, over the demos that reach ``phase``, of how many of that demo's steps
    in the phase changed the observation vector with each crafting action (its nearest of
    ``centroids``, as the crafting agents are trained), rounded up: how often the demos ever use
    each craft in the phase (GreedyRetry's caps)."""
    mine = (data.phase == phase) & data.changed
    demos = np.unique(data.trajectory[data.phase == phase])
    if not demos.size:
        raise ValueError(f"no demo reaches phase {PHASES[phase]}: its crafts have no caps")
    counts = np.zeros((len(demos), len(centroids)), dtype=np.int64)
    labels = nearest_codebook_action(data.action_vector[mine], centroids)
    np.add.at(counts, (np.searchsorted(demos, data.trajectory[mine]), labels), 1)
    return np.ceil(np.quantile(counts, quantile, axis=0)).astype(np.int64)


class RandomCodebookPolicy:
    """The untrained baseline of every codebook agent: uniformly random codebook actions."""

    def __init__(self, codebook: np.ndarray, seed: int):
        self.codebook, self.rng = codebook, np.random.default_rng(seed)

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        return self.codebook[self.rng.integers(len(self.codebook), size=len(obs["pov"]))]


# -------------------------------------------------------------------------------- artifacts
def save_artifact(path: str | Path, payload: dict[str, Any], meta: dict[str, Any]) -> None:
    """Save a component's artifact (``payload``: tensors, arrays, state dicts) with its provenance
    ``meta``."""
    atomic_write(path, lambda tmp: torch.save({"meta": meta, "payload": payload}, tmp))


def load_artifact(
    path: str | Path,
    expect: dict[str, Any] | None = None,
    script: str | None = None,
    payload_keys: tuple[str, ...] = (),
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Load (payload, meta) of an artifact, refusing it if ``script`` did not make it, ``expect``
    disagrees with its provenance or its payload lacks one of ``payload_keys`` (made by an older
    version of the script)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path} not found: run `python {script or 'the component script'}` first"
        )
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except OSError:
        raise  # a path problem (a directory, no permission), not the file's content
    except Exception as err:  # noqa: BLE001 - unpickling garbage fails in any of a dozen ways
        raise CorruptArtifactError(
            f"{path}: not readable as a checkpoint ({_brief(err)}); the file is damaged: "
            f"rerun `python {script or 'the component script'}`"
        ) from err
    if not (
        isinstance(blob, dict)
        and isinstance(blob.get("meta"), dict)
        and isinstance(blob.get("payload"), dict)
    ):
        raise CorruptArtifactError(
            f"{path}: not a checkpoint of this project (no meta and payload dicts); rerun "
            f"`python {script or 'the component script'}`"
        )
    meta = blob["meta"]
    if script is not None:
        check_provenance(meta, {"script": script}, path)
    check_provenance(meta, expect, path)
    missing = [key for key in payload_keys if key not in blob["payload"]]
    if missing:
        raise ArtifactMismatchError(
            f"{path} lacks {missing}: an older {meta.get('script')} made it; rerun it"
        )
    return blob["payload"], meta


def cpu_model() -> str:
    """lscpu's "Model name" (platform.processor() where there is no lscpu)."""
    try:
        lines = subprocess.run(
            ["lscpu"], capture_output=True, text=True, check=True
        ).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown"
    return next(
        (line.split(":", 1)[1].strip() for line in lines if line.startswith("Model name")),
        "unknown",
    )


def git_commit() -> str:
    """The project's commit, with ``+changes`` where tracked files differ from it ("unknown"
    outside a git checkout)."""
    here = str(Path(__file__).resolve().parent)
    try:
        commit = subprocess.run(
            ["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+changes" if dirty else "")


def run_record(threads: int) -> dict[str, Any]:
    """What a results file records of its run: the commit, the full command, the CPU model, the
    torch threads and the package versions."""
    import sklearn  # only for its version

    return {
        "commit": git_commit(),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "cpu_model": cpu_model(),
        "nproc": os.cpu_count(),
        "threads": threads,
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "numpy": np.__version__,
            "gymnasium": gymnasium.__version__,
            "scikit-learn": sklearn.__version__,
        },
    }


def provenance(
    script: str, args: Any, codebooks: Codebooks | None = None, **extra: Any
) -> dict[str, Any]:
    """What made an artifact: the script, its flags and seed, the obfuscation key, data and codebook
    fingerprints (from the codebooks it was built on) and anything in ``extra``."""
    meta = {
        "script": script,
        "flags": {k: v for k, v in vars(args).items()},
        "seed": int(args.seed),
    }
    if codebooks is not None:
        for key in (
            "obf_key",
            "texture_key",
            "data_fingerprint",
            "codebook_fingerprint",
            "log_threshold",
            "stone_threshold",
        ):
            meta[key] = codebooks.meta[key]
    meta.update(extra)
    return meta
