"""The phases of ObtainDiamond and where a demo crosses them (paper: Method, "The Scheduler"): the
phase names, the env ids and evaluation worlds, each phase's reward event, a demo's division points
from its rewards, and the log, stone and iron thresholds learned from the demos."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from mineworld import cli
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
# ``REPORTING_WORLDS + i``. Both are development worlds: choices are made on sweep_keys.py's
# development table and headline figures come from its report protocol (fresh keys and worlds).
# Training envs use small seeds (--seed + i).
EVAL_WORLDS = {"tuning": 1_000_000, "reporting": 2_000_000}
# The hierarchy's own training episodes (hierarchy.play.record_endings, for shield.py): training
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
# point (the thresholds' counts are not in the sparse stream). Past the paper, hierarchy.policy's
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
