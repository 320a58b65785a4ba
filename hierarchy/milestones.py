"""Table 3 (paper: Experiments): the milestones of ObtainDiamond episodes and their table.

The item an episode reached is read from its sparse rewards only (MineRL pays each item's value the
first time): each value names its item, except that the stick and the crafting table both pay 4 and
the stone pickaxe and the furnace both pay 32. As in the paper's Table 3, one 4 counts as the stick
and two as the crafting table, one 32 as the stone pickaxe and two as the furnace, so the
milestones' score column reads 0, 1, 3, 7, 11, 19, 35, 67, 99, 163, ...; an episode ends at the
furthest milestone whose reward it was paid.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import seihai
from mineworld.items import REWARD_VALUES

# Table 3's rows in the paper's order, extended past the paper: (agent whose phase the
# item belongs to, item). In the paper-faithful hierarchy RandomSearch plays everything after the
# stone tools (PAPER_AGENT_OF).
MILESTONES = (
    ("ChopTree", "none"),
    ("ChopTree", "log"),
    ("CraftWoodenPickaxe", "planks"),
    ("CraftWoodenPickaxe", "stick"),
    ("CraftWoodenPickaxe", "crafting_table"),
    ("CraftWoodenPickaxe", "wooden_pickaxe"),
    ("DigStone", "cobblestone"),
    ("CraftStonePickaxe", "stone_pickaxe"),
    ("CraftStonePickaxe", "furnace"),
    ("RandomSearch", "iron_ore"),
    ("CraftIronPickaxe", "iron_ingot"),
    ("CraftIronPickaxe", "iron_pickaxe"),
    ("SearchDiamond", "diamond"),
)
PAPER_AGENT_OF = {"CraftIronPickaxe": "RandomSearch", "SearchDiamond": "RandomSearch"}
# The item whose first reward counts as the agent's success (the paper's "Rate" column).
AGENT_GOALS = {
    "ChopTree": "log",
    "CraftWoodenPickaxe": "wooden_pickaxe",
    "DigStone": "cobblestone",
    "CraftStonePickaxe": "stone_pickaxe",
    "RandomSearch": "iron_ore",
    "CraftIronPickaxe": "iron_pickaxe",
    "SearchDiamond": "diamond",
}
# 1, 2, 4, ..., 1024: distinct bits
REWARD_BITS = np.array(sorted(set(REWARD_VALUES.values())), dtype=np.int64)


def reward_column(value: int) -> int:
    """The column of REWARD_BITS (of reward_counts' counts) that counts the reward ``value``."""
    return int(np.flatnonzero(REWARD_BITS == value)[0])


def _milestone_requirements() -> list[tuple[int, int]]:
    """(reward value, times paid) each milestone needs: the second item paying a shared value needs
    it twice."""
    requirements, seen = [(0, 0)], {}
    for _, item in MILESTONES[1:]:
        value = REWARD_VALUES[item]
        seen[value] = seen.get(value, 0) + 1
        requirements.append((value, seen[value]))
    return requirements


MILESTONE_REQUIREMENTS = _milestone_requirements()
# seihai.PHASE_GATES as (column of REWARD_BITS, times paid), for the gated or pinned hierarchy's
# step.
GATE_COLUMNS = tuple((reward_column(value), times) for value, times in seihai.PHASE_GATES)
# 0, 1, 3, 7, 11, 19, 35, ...
MILESTONE_SCORES = np.cumsum([value for value, _ in MILESTONE_REQUIREMENTS])


def reward_counts(sparse_rewards: np.ndarray) -> np.ndarray:
    """(..., len(REWARD_BITS)) how often each reward value appears in steps' sparse rewards (...,):
    a step's sparse reward is a sum of distinct values (items never pay twice, and the two items
    sharing a value are both crafted, one per step), so its bits are the values paid."""
    reward = np.rint(np.asarray(sparse_rewards, dtype=np.float64)).astype(np.int64)
    return ((reward[..., None] & REWARD_BITS) > 0).astype(np.int64)


def milestone_index(counts: np.ndarray) -> np.ndarray:
    """(...,) index into MILESTONES of the furthest milestone paid, from (..., len(REWARD_BITS))
    episode counts."""
    counts = np.asarray(counts)
    reached = np.zeros(counts.shape[:-1], dtype=np.int64)
    for index, (value, times) in enumerate(MILESTONE_REQUIREMENTS[1:], start=1):
        paid = counts[..., reward_column(value)] >= times
        reached = np.where(paid, index, reached)
    return reached


# ------------------------------------------------------------------------------------- Table 3
def table3(milestones: np.ndarray, scores: np.ndarray, paper: bool = False) -> dict[str, Any]:
    """Table 3 of one evaluation: per milestone its episodes, per agent the rate (share of episodes
    reaching its goal item) and the conditional rate (rate / the previous agent's rate), and the
    score statistics. ``paper``: the paper's five agents, RandomSearch's goal the iron ore and its
    rows every item after the stone tools."""
    milestones, scores = np.asarray(milestones), np.asarray(scores, dtype=np.float64)
    n = len(milestones)
    ending = np.bincount(milestones, minlength=len(MILESTONES))
    agent_of = PAPER_AGENT_OF if paper else {}
    rows = [
        {
            "agent": agent_of.get(agent, agent),
            "item": item,
            "score": int(MILESTONE_SCORES[i]),
            "episodes": int(ending[i]),
        }
        for i, (agent, item) in enumerate(MILESTONES)
    ]
    agents, previous_rate = [], 1.0
    for agent, goal in AGENT_GOALS.items():
        if agent in agent_of:
            continue
        rate = goal_rate(milestones, goal)
        conditional = rate / previous_rate if previous_rate > 0 else float("nan")
        agents.append({"agent": agent, "goal": goal, "rate": rate, "conditional_rate": conditional})
        previous_rate = rate
    values, counts = np.unique(scores, return_counts=True)
    return {
        "episodes": n,
        "rows": rows,
        "agents": agents,
        "mean_score": float(scores.mean()) if n else float("nan"),
        "score_se": float(scores.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"),
        "score_distribution": {f"{v:g}": int(c) for v, c in zip(values, counts)},
    }


def goal_rate(milestones: np.ndarray, goal: str) -> float:
    """Share of episodes whose furthest milestone is ``goal``'s or beyond."""
    index = [item for _, item in MILESTONES].index(goal)
    return float((np.asarray(milestones) >= index).mean()) if len(milestones) else float("nan")


def median_milestone_steps(reached_at: np.ndarray) -> list[float]:
    """Per milestone, the median step at which the episodes that reached it (or one beyond it) got
    there, from (episodes, len(MILESTONES)) steps with -1 for never; nan where none did."""
    reached_at = np.asarray(reached_at, dtype=np.float64)
    return [
        float(np.median(column[column >= 0])) if (column >= 0).any() else float("nan")
        for column in reached_at.T
    ]


def percent(x: float) -> str:
    return "  -   " if np.isnan(x) else f"{100 * x:5.1f}%"


def format_table3(table: dict[str, Any]) -> str:
    """The paper's Table 3, with a last column where the evaluation timed the milestones: the
    median step of the episode at which they were reached."""
    rate = {a["agent"]: a for a in table["agents"]}
    median_steps = table.get("median_steps")
    lines = [
        f"{'Agent':20s}{'Item':16s}{'Score':>7s}{'# Episode':>11s}{'Cond. Rate':>12s}{'Rate':>9s}"
        + (f"{'Median step':>13s}" if median_steps else "")
    ]
    for i, row in enumerate(table["rows"]):
        first = i == 0 or table["rows"][i - 1]["agent"] != row["agent"]
        agent = rate[row["agent"]]
        rates = f"{percent(agent['conditional_rate']):>12s}{percent(agent['rate']):>9s}"
        lines.append(
            f"{row['agent'] if first else '':20s}{row['item']:16s}"
            f"{row['score']:7d}{row['episodes']:11d}"
            + (rates if first else " " * len(rates) if median_steps else "")
            + (f"{median_steps[i]:13.0f}" if median_steps else "")
        )
    lines.append(
        f"mean score {table['mean_score']:.2f} +- {table['score_se']:.2f} (s.e.) over "
        f"{table['episodes']} episodes; score distribution: "
        + ", ".join(f"{s}: {c}" for s, c in table["score_distribution"].items())
    )
    return "\n".join(lines)
