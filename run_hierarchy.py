"""SEIHAI end to end (paper: Experiments, Table 3): make what is missing, play ObtainDiamond, print
Table 3.

Composition and evaluation only; every algorithm lives in its component script. With no arguments
this makes whatever is missing under ``--data-dir`` and ``--artifacts`` (dataset, codebooks, the
agents, the scheduler) by running each script's ``train(parse_args([...]))`` with its defaults,
printing each stage and its wall time, then plays ``--episodes`` vectorized, seeded ObtainDiamond
episodes in which the scheduler picks the agent of every env at every step, and prints Table 3 for
this run.

Six hierarchies (``--methods``). ``SEIHAI`` (the default) is the paper's five agents with
RandomSearch's threshold rising to the end of the episode. ``SEIHAI (paper)`` is the paper's own
last step: RandomSearch with the exploration threshold at one after the first iron ore (its
scheduler divides the demos there, scheduler.py --phases 7 --iron-threshold 1); both have the
paper's Table 3 rows. Past the paper: ``SEIHAI (gated)`` is the same five agents with
two hand-over rules, a hand-over only where the scheduler is sure (``--hand-over-confidence``) and a
gate that holds an env in a phase until the sparse rewards pay its division event or the demos'
patience runs out (``--gate``, ``--gate-patience``); ``SEIHAI (7 agents)`` is RandomSearch until
the learned iron threshold of iron ores, then CraftIronPickaxe (craft_iron.py) until the iron
pickaxe, then SearchDiamond (search_ore.py --phase SearchDiamond), behind the same gate;
``SEIHAI (iron search)`` is those seven with an iron-ore search agent of its own (search_ore.py
--phase RandomSearch --before-goal 30) in RandomSearch's place, the same recipe digging stone in
DigStone's (search_ore.py --phase DigStone) and chopping trees in ChopTree's (search_ore.py
--phase ChopTree), CraftStonePickaxe cloned (craft_wooden.py --phase CraftStonePickaxe), both
crafting agents acting greedily with retries, handing envs to CraftStonePickaxe only where the
scheduler is sure and to SearchDiamond as soon as the iron pickaxe is paid; its scheduler and both
crafting agents are ensembles of five classifiers (--ensemble 5), and an env goes back to ChopTree
only where the ensemble is sure. With ``--shield`` it plays behind a shield (shield.py): first
this script records ``--shield-episodes`` of its episodes without the shield on training worlds
(record_endings), then shield.py learns from them which actions end an episode unpaid, and the
shield replaces those actions. ``SEIHAI (extended)``, the one the README puts forward, is the iron
search without the shield, with bounded returns (a step back to an earlier phase waits until the
current phase stalls, a visit back lasts the demos' measure of that phase: ``--return-patience``)
and capped crafts (CraftWoodenPickaxe makes no craft more often a visit than any demo does there:
``--craft-cap-quantile``).

``--compare`` adds the other hierarchies and the baselines, each trained on the same data:
uniformly random actions, flat behaviour cloning (feed-forward, with a GRU, and with the iron
vocabulary) and flat SQIL, each one policy for the whole task that acts over every phase's actions
and sees the pov and the observation vector.
``--seeds`` trains and evaluates every method once per training seed (jobs run here, in
``--workers`` processes or as Ray tasks) and prints per method the mean score over seeds and the
interquartile mean over all episodes, each with a 95% bootstrap interval. Evaluation worlds are
``--eval-seed tuning`` (the default: every choice is made there) or ``reporting`` (headline
figures).

The item an episode reached is read from its sparse rewards only (MineRL pays each item's value the
first time): each value names its item, except that the stick and the crafting table both pay 4 and
the stone pickaxe and the furnace both pay 32. As in the paper's Table 3, one 4 counts as the stick
and two as the crafting table, one 32 as the stone pickaxe and two as the furnace, so the
milestones' score column reads 0, 1, 3, 7, 11, 19, 35, 67, 99, 163, ...; an episode ends at the
furthest milestone whose reward it was paid.

An artifact is "missing" when its file is absent or refuses to load for the current data or
codebooks (every artifact records what made it), so changing the dataset rebuilds everything
downstream of it; it is rebuilt too when it was made with other values of the flags its component
always runs with (``Component.flags``).

    python run_hierarchy.py                       # default pipeline, Table 3 of 200 episodes
    python run_hierarchy.py --methods "SEIHAI (paper)" "SEIHAI (7 agents)"
        # the paper's last step (threshold one after iron ore); past the paper
    python run_hierarchy.py --quick
        # tiny sizes into data_quick/ and artifacts_quick/, minutes
    python run_hierarchy.py --compare
        # random, flat BC, flat BC (GRU), flat SQIL and the five hierarchies
    python run_hierarchy.py --compare --seeds 1 2 3 --eval-seed reporting   # a multi-seed table
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats
import torch

import choptree
import craft_iron
import craft_stone
import craft_wooden
import digstone
import discretize
import flat_bc
import mineworld
import mineworld.data
import random_search
import scheduler
import search_ore
import seihai
import shield
import video
from mineworld import cli
from mineworld.demos import write_dataset
from mineworld.items import REWARD_VALUES
from mineworld.rules import TASKS

# ------------------------------------------------------------------------------------- milestones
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
PROGRESS_EVERY = 500  # evaluation steps between progress lines
# 1, 2, 4, ..., 1024: distinct bits
REWARD_BITS = np.array(sorted(set(REWARD_VALUES.values())), dtype=np.int64)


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
GATE_COLUMNS = tuple(
    (int(np.flatnonzero(REWARD_BITS == value)[0]), times) for value, times in seihai.PHASE_GATES
)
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
        paid = counts[..., int(np.flatnonzero(REWARD_BITS == value)[0])] >= times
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


def _percent(x: float) -> str:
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
        rates = f"{_percent(agent['conditional_rate']):>12s}{_percent(agent['rate']):>9s}"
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


# ------------------------------------------------------------------------------------- playing
@dataclass(frozen=True)
class ReturnRule:
    """The demos' measure of each phase (each (n_phases,)), learned like the thresholds: ``steps``
    its length, ``changes`` how often the observation vector changes in it and ``stalls`` its
    longest run of steps without a change, each the same quantile over the demos
    (seihai.phase_patience, seihai.phase_changes, seihai.phase_stalls)."""

    steps: np.ndarray
    changes: np.ndarray
    stalls: np.ndarray  # each phase's longest run of steps without a vector change (phase_stalls)


class Hierarchy:
    """SEIHAI's composition: the scheduler picks each env's phase from its observation and that
    phase's agent acts, on its own envs' rows only (one network pass per env step). Agents keep
    per-env state (frame stacks, exploration schedules) by env index (``env_ids``); an env handed to
    an agent this step (or starting an episode) is flagged in the agent's ``reset_mask``, so the
    agent starts it afresh.

    ``gated`` (past the paper): the scheduler's phase is capped at the furthest phase whose division
    event (seihai.PHASE_GATES) the episode's sparse rewards have paid, read through
    ``observe_reward``. The scheduler sees only the obfuscated vector, and off the demos'
    distribution it sends envs ahead, e.g. to RandomSearch with the stone pickaxe but no furnace;
    the rewards say which phases cannot have begun. ``patience`` (n_phases,) steps
    (seihai.phase_patience) opens a shut gate once an env has spent that long in the phase before
    it, so an agent that cannot pay the event (too few cobblestones for both stone tools) does not
    hold its envs forever.

    ``confidence`` (past the paper): an env enters a phase of ``confident_phases`` (default:
    every phase) only where the scheduler gives it at least this probability
    (``scheduler.probabilities``). At a division point learned as a threshold the classifier is
    sure on the threshold's side and unsure one short of it (11 and 10 cobblestones, 3 and 2 iron
    ores); a hand-over on an unsure step comes too early, and the gate cannot tell, since
    the sparse rewards pay an item once. Past an episode's first step, an env enters the first phase
    (ChopTree) only by going back to it; off the demos' inventories one classifier can be sure of it
    where an ensemble is not (scheduler.py --ensemble).

    ``pinned_phases`` (past the paper): an env whose sparse rewards have paid the division event
    of one of these phases (seihai.PHASE_GATES) is in that phase or a later one, whatever the
    scheduler says. For SearchDiamond the event, the iron pickaxe, is the division point itself,
    and the demos never leave the last phase; the scheduler, which has seen no state past the
    demos' diamonds, sends envs holding an iron pickaxe back to the iron search.

    ``shield`` (past the paper): ``shield(obs, action)`` may replace any agent's action, after the
    agents have acted (shield.py: an action its critic, fitted to the hierarchy's own episodes,
    expects to end the episode).

    ``returns`` (past the paper): the demos only ever move forward, so a step back (the scheduler
    sending an env to an earlier phase, e.g. back to ChopTree for more logs) is what no demo shows,
    and the ReturnRule holds it to the demos' measure of the phases. A step back waits until the
    env's current phase has stalled: its observation vector unchanged for as long as the demos
    ever go without a change there (a phase still gathering or crafting is not left). A visit to
    an earlier phase than the env's furthest ends once the env has spent that phase's patience in
    it or changed its vector as often as the demos do there, and the env goes back to its
    furthest phase. Without it, an inventory no demo holds (a crafting table, sticks and a few
    logs) can keep the scheduler sure of ChopTree for the rest of the episode."""

    def __init__(
        self,
        scheduler: Any,
        agents: list[Any],
        gated: bool = False,
        patience: np.ndarray | None = None,
        confidence: float = 0.0,
        confident_phases: tuple[int, ...] | None = None,
        pinned_phases: tuple[int, ...] = (),
        shield: Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray] | None = None,
        returns: ReturnRule | None = None,
    ):
        self.scheduler, self.agents, self.gated, self.patience = scheduler, agents, gated, patience
        self.shield, self.returns = shield, returns
        if not all(1 <= phase < len(agents) for phase in pinned_phases):
            raise ValueError(
                f"pinned phases {pinned_phases}: only phases 1 to {len(agents) - 1} have a "
                "division event to pin them by"
            )
        self.confidence, self.pinned_phases = confidence, pinned_phases
        # (n_phases,) whether entering each phase needs the confidence
        everywhere = range(len(agents))
        self.needs_confidence = np.isin(
            everywhere, list(everywhere if confident_phases is None else confident_phases)
        )
        # each env's phase at its last step (-1: none yet), its steps in that phase, its sparse
        # payments this episode and the furthest phase its patience opened
        self.memory = seihai.EnvMemory(
            phase=np.int64(-1),
            steps=np.int64(0),
            paid=np.zeros(len(REWARD_BITS), dtype=np.int64),
            opened=np.int64(0),
        )
        # with ``returns``: each env's furthest phase, its observation vector changes in its
        # current phase, its steps since the vector last changed, and the vector it last acted on
        self.visits = seihai.EnvMemory(
            furthest=np.int64(-1),
            changes=np.int64(0),
            stalled=np.int64(0),
            vector=np.zeros(64, np.float32),
        )
        # env steps each agent acted (diagnostic)
        self.phase_steps = np.zeros(len(agents), dtype=np.int64)

    def observe_reward(self, reward: np.ndarray, env_ids: np.ndarray) -> None:
        """Count the sparse rewards the envs ``env_ids`` were just paid (the rollout calls this
        after each step, after ``act`` for the same envs); only the gate and the pins read them, so
        a hierarchy with neither keeps no count."""
        if self.gated or self.pinned_phases:
            rows, _ = self.memory.rows(len(env_ids), None, env_ids)
            self.memory["paid"][rows] += reward_counts(reward)

    def open_gates(self, rows: np.ndarray, wanted: np.ndarray) -> np.ndarray:
        """(len(rows),) the furthest phase each env may be in: the one its payments so far allow,
        or further where patience opened the gate. An env the scheduler wants further (``wanted``,
        after the confidence rule) that has spent its patience in the allowed phase since it entered
        it gets the next one, and keeps it for the episode (``memory["opened"]``)."""
        memory = self.memory
        allowed = memory["opened"][rows]
        for phase, (column, times) in enumerate(GATE_COLUMNS, start=1):
            allowed = np.where(
                memory["paid"][rows, column] >= times, np.maximum(phase, allowed), allowed
            )
        if self.patience is not None:
            current = memory["phase"][rows]
            waited = (
                (current == allowed)
                & (wanted > allowed)
                & (memory["steps"][rows] >= self.patience[np.maximum(current, 0)])
            )
            allowed = np.where(waited, allowed + 1, allowed)
            memory["opened"][rows[waited]] = allowed[waited]
        return allowed

    def end_visits(
        self,
        rows: np.ndarray,
        phase: np.ndarray,
        vector: np.ndarray,
        reset_mask: np.ndarray | None,
        env_ids: np.ndarray | None,
    ) -> np.ndarray:
        """``phase`` with the ReturnRule applied: a step back waits for the current phase to
        stall, and a visit to an earlier phase than the env's furthest that has run its course
        goes back to the furthest."""
        rule, visits = self.returns, self.visits
        _, fresh = visits.rows(len(rows), reset_mask, env_ids)
        current = self.memory["phase"][rows]
        changed = ~fresh & seihai.inventory_changed(visits["vector"][rows], vector)
        visits["vector"][rows] = vector
        visits["changes"][rows] += changed
        visits["stalled"][rows] = np.where(changed, 0, visits["stalled"][rows] + 1)
        was = np.maximum(current, 0)
        busy = (current >= 0) & (phase < current) & (visits["stalled"][rows] < rule.stalls[was])
        phase = np.where(busy, current, phase)
        furthest = visits["furthest"][rows]
        spent = (
            (current >= 0)
            & (current < furthest)
            & (
                (self.memory["steps"][rows] >= rule.steps[was])
                | (visits["changes"][rows] >= rule.changes[was])
            )
        )
        phase = np.where(spent, np.maximum(phase, furthest), phase)
        visits["furthest"][rows] = np.maximum(furthest, phase)
        return phase

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        rows, _ = self.memory.rows(len(obs["vector"]), reset_mask, env_ids)
        if self.confidence > 0:
            probabilities = self.scheduler.probabilities(obs)
            phase = probabilities.argmax(axis=1)
            current = self.memory["phase"][rows]
            unsure = (
                (current >= 0)
                & self.needs_confidence[phase]
                & (probabilities[np.arange(len(phase)), phase] < self.confidence)
            )
            phase = np.where(unsure, current, phase)
        else:
            phase = self.scheduler.predict(obs)
        if self.gated:
            phase = np.minimum(phase, self.open_gates(rows, phase))
        for pinned in self.pinned_phases:
            column, times = GATE_COLUMNS[pinned - 1]
            phase = np.where(
                self.memory["paid"][rows, column] >= times, np.maximum(phase, pinned), phase
            )
        if self.returns is not None:
            phase = self.end_visits(rows, phase, obs["vector"], reset_mask, env_ids)
        # a new episode (phase -1) is handed to its first agent afresh
        handed_over = phase != self.memory["phase"][rows]
        self.memory["steps"][rows] = np.where(handed_over, 1, self.memory["steps"][rows] + 1)
        if self.returns is not None:
            for counter in (self.visits["changes"], self.visits["stalled"]):
                counter[rows] = np.where(handed_over, 0, counter[rows])
        action = np.zeros((len(phase), 64), dtype=np.float32)
        for p in np.unique(phase):
            mine = np.flatnonzero(phase == p)
            action[mine] = self.agents[p].act(
                seihai.take_rows(obs, mine), handed_over[mine], rows[mine]
            )
        self.memory["phase"][rows] = phase
        self.phase_steps += np.bincount(phase, minlength=len(self.agents))
        return action if self.shield is None else self.shield(obs, action)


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


# ------------------------------------------------------------------------------------- the pipeline
@dataclass(frozen=True)
class Component:
    """One component script: its module, artifact file, the flags ``--quick`` adds to its defaults,
    (flag, artifact) pairs naming the other artifacts it builds on, flags it always runs with (a
    baseline made by another script, or another configuration of its own), and the flags it needs on
    real MineRL (its env ids; no phase-start evaluation, which needs mineworld)."""

    module: str
    artifact: str
    quick_flags: tuple[str, ...] = ()
    needs_codebooks: bool = True
    inputs: tuple[tuple[str, str], ...] = ()
    flags: tuple[str, ...] = ()
    minerl_flags: tuple[str, ...] = ("--eval-episodes", "0")

    @property
    def script(self) -> Any:
        """The component's script module (imported by name at the top of this file)."""
        return SCRIPTS[self.module]

    @property
    def name(self) -> str:
        """The stage's name: the script's, or the artifact's for another configuration of a
        script."""
        return Path(self.artifact).stem if self.flags else self.module


CODEBOOKS = Component(
    "discretize",
    "codebooks.npz",
    ("--kmeans-n-init", "1", "--dp-n-init", "1", "--max-kmeans-samples", "5000"),
    False,
    minerl_flags=(),
)
CHOPTREE_MINERL_FLAGS = (
    "--treechop-env-id",
    seihai.TREECHOP,
    "--env-id",
    seihai.OBTAIN_DIAMOND_DENSE,
)
CHOPTREE_QUICK_FLAGS = (
    "--total-steps",
    "1000",
    "--num-envs",
    "8",
    "--learning-starts",
    "200",
    "--buffer-size",
    "1000",
    "--max-episode-steps",
    "200",
    "--eval-episodes",
    "0",
)
# The paper's five agents in PHASES order, then the scheduler.
PAPER_AGENTS = (
    Component("choptree", "choptree.pt", CHOPTREE_QUICK_FLAGS, minerl_flags=CHOPTREE_MINERL_FLAGS),
    Component("craft_wooden", "craft_wooden.pt", ("--eval-episodes", "0")),
    Component("digstone", "digstone.pt", ("--epochs", "1", "--eval-episodes", "0")),
    Component("craft_stone", "craft_stone.pt", ("--eval-episodes", "0")),
    Component(
        "random_search",
        "random_search.pt",
        ("--eval-episodes", "0"),
        inputs=(("--digstone", "digstone.pt"),),
    ),
)
SCHEDULER = Component("scheduler", "scheduler.pt", ("--eval-episodes", "0"))
# The paper-faithful hierarchy ("SEIHAI (paper)"): after the first iron ore, RandomSearch with its
# exploration threshold at one ("in the hope that it can obtain any left items by luck"); its
# scheduler splits there.
RANDOM_SEARCH_AT_ONE = Component(
    "random_search",
    "random_search_one.pt",
    inputs=(("--digstone", "digstone.pt"),),
    # its actions are random_search's random_actions
    flags=("--start-threshold", "1", "--eval-episodes", "0"),
)
PAPER_SCHEDULER = Component(
    "scheduler",
    "scheduler_paper.pt",
    ("--eval-episodes", "0"),
    flags=("--phases", "7", "--iron-threshold", "1"),
)
# Past the paper ("SEIHAI (7 agents)"): RandomSearch until the learned iron threshold of
# iron ores, then the smelting and crafting agent, then the diamond search trained on its phase's
# demos; its scheduler is capped by the rewards paid (Hierarchy's gate).
SEVEN_SCHEDULER = Component(
    "scheduler", "scheduler_seven.pt", ("--eval-episodes", "0"), flags=("--phases", "7")
)
# The search agents' recipe past the paper (search_ore.py's defaults, written out so that a change
# of default cannot change a hierarchy unseen): LarMI on a search phase's demo steps at most 30
# before its goal's reward, 24 epochs, sampled near-greedily; chosen for the iron ore and applied
# unchanged to the diamond (docs/findings.md).
BEFORE_GOAL_SEARCH = ("--before-goal", "30", "--temperature", "0.05", "--epochs", "24")


def search_component(artifact: str, phase: str, *extra_flags: str) -> Component:
    """search_ore.py with the recipe (BEFORE_GOAL_SEARCH) on ``phase``'s demos, saved as
    ``artifact``; ``extra_flags`` are the rest of the flags it always runs with."""
    return Component(
        "search_ore",
        artifact,
        ("--epochs", "1", "--eval-episodes", "0"),
        flags=("--phase", phase, *BEFORE_GOAL_SEARCH, *extra_flags),
    )


# SearchDiamond sees the pov's colours: on the default textures the grey luma of a diamond ore's
# marks is within 6 of an iron ore's (190 against 184), and a grey network walks past diamonds in
# view.
CRAFT_IRON = Component("craft_iron", "craft_iron.pt", ("--eval-episodes", "0"))
EXTENDED_AGENTS = (
    *PAPER_AGENTS,
    CRAFT_IRON,
    search_component("search_diamond.pt", "SearchDiamond", "--colour"),
)
# Past the paper ("SEIHAI (iron search)"): the seven agents with an iron-ore search of its own in
# RandomSearch's place, LarMI on the demo steps that lead to an iron ore, sampled near-greedily,
# and the CraftStonePickaxe phase behaviour-cloned like CraftWoodenPickaxe in place of the paper's
# uniform agent, which spends the furnace's cobblestones on stone pickaxes; both crafting agents
# act greedily with retries, so that no planks go on sampled clicks. Its exploration threshold
# rises to one over 24000 steps, not RandomSearch's 6000: the phase lasts about 2,400 steps of an
# episode, and the slower rise leaves the network in charge for more of them.
SEARCH_IRON = search_component("search_iron.pt", "RandomSearch", "--steps-to-one", "24000")
# Its two crafting agents and its scheduler are each five classifiers averaged (--ensemble): one
# training seed's greedy classifier can loop where its peers do not.
ENSEMBLE = ("--ensemble", "5")
CRAFT_WOODEN_ENSEMBLE = Component(
    "craft_wooden",
    "craft_wooden_ensemble.pt",
    ("--eval-episodes", "0"),
    flags=("--greedy", *ENSEMBLE),
)
CRAFT_STONE_ENSEMBLE = Component(
    "craft_wooden",
    "craft_stone_bc_ensemble.pt",
    ("--eval-episodes", "0"),
    flags=("--phase", "CraftStonePickaxe", "--greedy", *ENSEMBLE),
)
SEVEN_SCHEDULER_ENSEMBLE = Component(
    "scheduler",
    "scheduler_seven_ensemble.pt",
    ("--eval-episodes", "0"),
    flags=("--phases", "7", *ENSEMBLE),
)
# Its DigStone phase is played by the search's recipe too, trained on the DigStone phase's demo
# steps at most 30 before a cobblestone: it collects the stone threshold's cobblestones in fewer
# steps than the paper's DigStone, and the steps saved go to the iron search.
SEARCH_STONE = search_component("search_stone.pt", "DigStone")
# The same recipe chops the trees, on the ObtainDiamond demos' ChopTree steps at most 30 before a
# log (0 env frames): it collects the log threshold's logs in about half the steps of SQIL's
# ChopTree.
SEARCH_LOG = search_component("search_log.pt", "ChopTree")
# The shield (shield.py), fitted to the rollouts ENDINGS the unshielded hierarchy recorded on its
# training worlds (record_endings).
ENDINGS = "endings.npz"
SHIELD = Component(
    "shield", "shield.pt", ("--epochs", "1"), inputs=(("--rollouts", ENDINGS),), minerl_flags=()
)
IRON_SEARCH_AGENTS = (
    SEARCH_LOG,
    CRAFT_WOODEN_ENSEMBLE,
    SEARCH_STONE,
    CRAFT_STONE_ENSEMBLE,
    SEARCH_IRON,
    *EXTENDED_AGENTS[5:],
)


@dataclass(frozen=True)
class HierarchySpec:
    """One hierarchy of ``--methods``: its agents in PHASES order (five: the paper's phases, or
    seven), its scheduler, and its hand-over rules (Hierarchy): ``gated`` caps each env's phase by
    the rewards paid (``--gate``, ``--gate-patience``), an env enters a phase of ``confident``
    only where the scheduler is sure of it (``--hand-over-confidence``), and an env stays in a
    phase of ``pinned`` or later once the rewards have paid its division event. ``returns``: its
    steps back to an earlier phase are bounded by the demos' measure of that phase
    (``--return-patience``, ReturnRule). ``capped``: the agents of these phases (greedy crafting
    agents) use each craft at most as often a visit as the demos do in that phase
    (``--craft-cap-quantile``, seihai.crafting_caps). ``shielded``: it plays behind a shield
    fitted to its own episodes (``--shield``).
    ``seven_rows``: its Table 3 has a row for each of seven agents (else the paper's five rows).
    ``films``: its videos' folder."""

    agents: tuple[Component, ...]
    scheduler: Component
    gated: bool = False
    confident: tuple[int, ...] = ()
    pinned: tuple[int, ...] = ()
    returns: bool = False
    capped: tuple[int, ...] = ()
    shielded: bool = False
    seven_rows: bool = False
    films: str = "hierarchy"


# Past the paper. Its hand-over into CraftStonePickaxe, which begins at a count the sparse rewards
# do not show (the stone threshold's cobblestones), waits for a sure scheduler. Its scheduler is an
# ensemble, and an env goes back to ChopTree (past an episode's start, the one phase entered only
# backwards) only where the ensemble's mean probability is sure: off the demos' inventories its
# members disagree, where a lone classifier can be sure. SearchDiamond begins where the iron
# pickaxe is paid, whatever the scheduler says. With --shield, a shield stops the actions that its
# own episodes on training worlds show end an episode (lava).
IRON_SEARCH = HierarchySpec(
    IRON_SEARCH_AGENTS,
    SEVEN_SCHEDULER_ENSEMBLE,
    gated=True,
    confident=(seihai.CHOP_TREE, seihai.CRAFT_STONE),
    pinned=(seihai.SEARCH_DIAMOND,),
    shielded=True,
    seven_rows=True,
    films="hierarchy_iron_search",
)
HIERARCHIES = {
    "SEIHAI (paper)": HierarchySpec(
        PAPER_AGENTS + (RANDOM_SEARCH_AT_ONE, RANDOM_SEARCH_AT_ONE),
        PAPER_SCHEDULER,
        films="hierarchy_paper",
    ),
    "SEIHAI (7 agents)": HierarchySpec(
        EXTENDED_AGENTS, SEVEN_SCHEDULER, gated=True, seven_rows=True, films="hierarchy_seven"
    ),
    "SEIHAI (iron search)": IRON_SEARCH,
    # SEIHAI (iron search) with bounded returns (Hierarchy's ``returns``): a step back to an
    # earlier phase waits until the current phase stalls, and a visit back lasts the demos'
    # measure of that phase; and CraftWoodenPickaxe makes no craft more often a visit than any
    # demo does there (a classifier looping on a second table spends the planks the pickaxe
    # needs). It plays without the shield.
    "SEIHAI (extended)": dataclasses.replace(
        IRON_SEARCH,
        returns=True,
        capped=(seihai.CRAFT_WOODEN,),
        shielded=False,
        films="hierarchy_extended",
    ),
    "SEIHAI (gated)": HierarchySpec(
        PAPER_AGENTS,
        SCHEDULER,
        gated=True,
        confident=tuple(range(len(PAPER_AGENTS))),
        films="hierarchy_gated",
    ),
    # the default: the paper's five agents, RandomSearch's threshold rising to the end of
    # the episode
    "SEIHAI": HierarchySpec(PAPER_AGENTS, SCHEDULER),
}
AGENTS = PAPER_AGENTS  # the default hierarchy's agents in PHASES order
# The flat baselines: one policy for the whole task over every phase's actions (crafting included),
# seeing the pov and the observation vector (flat_bc.py; choptree.py's SQIL without the hierarchy).
FLAT_BC_QUICK_FLAGS = ("--max-epochs", "1", "--eval-episodes", "0")
FLAT_BC = Component("flat_bc", "flat_bc.pt", FLAT_BC_QUICK_FLAGS)
FLAT_BC_GRU = Component(
    "flat_bc",
    "flat_bc_gru.pt",
    FLAT_BC_QUICK_FLAGS + ("--seq-len", "8", "--streams", "4"),
    flags=("--memory", "gru"),
)
# Flat SQIL gets the env frames the hierarchy's ChopTree uses, all in ObtainDiamond, with the whole
# demos.
FLAT_SQIL = Component(
    "choptree",
    "flat_sqil.pt",
    CHOPTREE_QUICK_FLAGS,
    flags=(
        "--treechop-fraction",
        "0",
        "--no-truncate-demos",
        "--action-set",
        "flat",
        "--obs-vector",
    ),
    minerl_flags=CHOPTREE_MINERL_FLAGS,
)
# --compare's methods in the order they are printed; the hierarchies last.
METHODS = (
    "random",
    "flat BC",
    "flat BC (GRU)",
    "flat BC (iron)",
    "flat SQIL",
    "SEIHAI (paper)",
    "SEIHAI (7 agents)",
    "SEIHAI (iron search)",
    "SEIHAI (extended)",
    "SEIHAI (gated)",
    "SEIHAI",
)
# Past the paper, for the hierarchies that reach iron: flat BC whose action set also holds the
# CraftIronPickaxe phase's smelting and crafting actions (craft_iron.py's set), so that it can make
# an iron pickaxe.
FLAT_BC_IRON = Component(
    "flat_bc",
    "flat_bc_iron.pt",
    FLAT_BC_QUICK_FLAGS,
    inputs=(("--craft-iron", "craft_iron.pt"),),
    flags=("--action-set", "iron"),
)
BASELINES = {
    "flat BC": FLAT_BC,
    "flat BC (GRU)": FLAT_BC_GRU,
    "flat BC (iron)": FLAT_BC_IRON,
    "flat SQIL": FLAT_SQIL,
}
# Every component script by module name, so that the dependencies are imports a reader and a tool
# can see.
SCRIPTS = {
    m.__name__: m
    for m in (
        discretize,
        choptree,
        craft_wooden,
        digstone,
        craft_stone,
        random_search,
        scheduler,
        flat_bc,
        craft_iron,
        search_ore,
        shield,
    )
}
# The scripts with a --threads flag: they get run_hierarchy's --threads, so that --workers N jobs of
# T threads each never ask for more threads than cores (torch stalls badly when its threads
# outnumber the idle cores).
THREADED = ("choptree", "digstone", "flat_bc", "search_ore", "shield")
QUICK_DATASET = {"treechop": 6, "obtain_diamond": 8}


@dataclass
class Pipeline:
    """Where things are, how big they are made and with which training seed; ``stages`` records each
    stage's wall time."""

    data_dir: Path
    artifacts: Path
    quick: bool
    device: str
    # real MineRL data and envs: never write a dataset, pass the components MineRL flags
    minerl: bool = False
    seed: int = 1  # every component is trained with --seed seed
    # torch CPU threads of the scripts that take --threads (the pixel agents, flat BC)
    threads: int = 2
    stages: list[dict[str, Any]] = field(default_factory=list)

    @property
    def run_prefix(self) -> str:
        """``runs/`` subdirectory of this pipeline's metrics: the artifacts directory's name and a
        hash of its full path, so two pipelines with different --artifacts never write to the same
        run."""
        return f"{self.artifacts.name}-{seihai.hash_strings([str(self.artifacts.resolve())])[:8]}"

    def path(self, component: Component) -> Path:
        return self.artifacts / component.artifact

    def stage(self, name: str, run: Any) -> Any:
        print(f"== stage {name} ...", flush=True)
        start = time.time()
        result = run()
        self.stages.append({"stage": name, "wall_seconds": time.time() - start})
        print(f"== stage {name} done in {time.time() - start:.1f}s", flush=True)
        return result

    def ensure_dataset(self) -> None:
        """Write the dataset if any of its three parts is absent or empty (an interrupted write is
        completed); a dataset already there is used as it is, whatever its size."""
        envs = (seihai.TREECHOP, seihai.OBTAIN_DIAMOND, seihai.OBTAIN_DIAMOND_DENSE)
        try:
            have = {
                env: len(mineworld.data.make(env, data_dir=self.data_dir).get_trajectory_names())
                for env in envs
            }
        except mineworld.data.DatasetError:
            have = {env: 0 for env in envs}
        if min(have.values()) > 0:
            print(f"dataset {self.data_dir}: {have} trajectories")
            return
        if self.minerl:
            raise FileNotFoundError(
                f"{self.data_dir}: no MineRL dataset ({have} trajectories); download it there "
                f"(minerl.data.download) or pass --data-dir"
            )
        sizes = QUICK_DATASET if self.quick else {}  # {}: mineworld.demos' defaults
        self.stage("dataset", lambda: write_dataset(self.data_dir, **sizes))

    def codebooks(self) -> seihai.Codebooks:
        expect = {"data_fingerprint": seihai.demos_fingerprint(str(self.data_dir))}
        try:
            codebooks = seihai.load_codebooks(self.path(CODEBOOKS), expect=expect)
            # codebooks without an iron threshold are rebuilt
            codebooks.iron_threshold  # noqa: B018
            return codebooks
        except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
            print(f"codebooks missing or unusable, rebuilding them: {why}")
        self.run_script(CODEBOOKS)
        return seihai.load_codebooks(self.path(CODEBOOKS), expect=expect)

    def flags(self, component: Component, *extra: str) -> list[str]:
        """The command line the pipeline runs ``component``'s script with."""
        flags = [
            "--data-dir",
            str(self.data_dir),
            "--out",
            str(self.path(component)),
            "--seed",
            str(self.seed),
            "--run-name",
            f"{self.run_prefix}/{component.name}",
            *component.flags,
        ]
        if component.needs_codebooks:
            flags += ["--codebooks", str(self.path(CODEBOOKS))]
        for flag, artifact in component.inputs:
            flags += [flag, str(self.artifacts / artifact)]
        if component.module in THREADED:
            flags += ["--threads", str(self.threads)]
        if self.quick:
            flags += list(component.quick_flags)
        if self.minerl:
            flags += list(component.minerl_flags)
        return flags + list(extra)

    def run_script(self, component: Component, *extra: str) -> None:
        module = component.script
        args = module.parse_args(self.flags(component, *extra))
        self.stage(component.name, lambda: module.train(args))

    def ensure(
        self,
        component: Component,
        codebooks: seihai.Codebooks,
        *extra: str,
        expect: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """The component's artifact metadata, training it first if it is missing or made for other
        codebooks (or, past the paper, for another iron threshold), or with other values of the
        flags the component always runs with (``Component.flags``), or disagrees with ``expect``
        (e.g. the shield's rollouts)."""
        expect = {"codebook_fingerprint": codebooks.fingerprint, **(expect or {})}
        args = component.script.parse_args(self.flags(component, *extra))
        if hasattr(component.script, "iron_threshold_of"):  # the scripts past the paper's phases
            expect["iron_threshold"] = component.script.iron_threshold_of(args, codebooks)
        path = self.path(component)
        try:
            # the script's own loader: it knows every reason to refuse its file
            self.load(component, expect)
            meta = seihai.load_artifact(path, expect, script=f"{component.module}.py")[1]
            wrong = other_flags(component, args, meta["flags"])
            if not wrong:
                return meta
            raise seihai.ArtifactMismatchError(f"{path} was made with other flags ({wrong})")
        except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
            print(f"{component.name} missing or unusable, rebuilding it: {why}")
            self.run_script(component, *extra)
        return seihai.load_artifact(path, expect, script=f"{component.module}.py")[1]

    def load(self, component: Component, expect: dict[str, Any] | None = None) -> Any:
        return component.script.load_policy(str(self.path(component)), self.device, expect=expect)

    def choptree_frames(self) -> int:
        """The env frames the hierarchy's ChopTree trains on with this pipeline's flags (flat SQIL's
        budget)."""
        return choptree.parse_args(self.flags(AGENTS[0])).total_steps


def other_flags(component: Component, args: argparse.Namespace, recorded: dict[str, Any]) -> str:
    """The flags of ``component.flags`` whose values in ``recorded`` (an artifact's flags) differ
    from ``args`` (what the pipeline trains it with), e.g. "steps_to_one: the file has 6000,
    expected 24000"; empty where they agree. A changed configuration of the pipeline, such as an
    agent's exploration schedule, must not run on a file made before it."""
    wanted = vars(args)
    wrong = []
    for flag in (f for f in component.flags if f.startswith("--")):
        dest = flag[2:].replace("-", "_")
        if dest not in wanted:  # --no-x of a BooleanOptionalAction
            dest = dest.removeprefix("no_")
        if dest not in recorded:
            wrong.append(f"{dest}: the file records no value, expected {wanted[dest]!r}")
        elif recorded[dest] != wanted[dest]:
            wrong.append(f"{dest}: the file has {recorded[dest]!r}, expected {wanted[dest]!r}")
    return "; ".join(wrong)


def env_frames(meta: dict[str, Any]) -> int:
    """Env frames an artifact's training used (offline components record none)."""
    return int(meta.get("env_frames", 0))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--data-dir",
        type=cli.output_dir,
        default=None,
        help="dataset root, written if missing (default: data, or data_quick with --quick)",
    )
    parser.add_argument(
        "--artifacts",
        type=cli.output_dir,
        default=None,
        help="directory of codebooks and checkpoints, made if missing (default: artifacts, or "
        "artifacts_quick with --quick); with several --seeds, one subdirectory seed<k> each",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes everywhere (dataset, training, episodes) in separate default directories",
    )
    parser.add_argument(
        "--compare",
        action="store_true",
        help="also evaluate random actions and the flat baselines (flat BC, flat BC with a GRU, "
        "flat BC with the iron vocabulary, flat SQIL; made if missing) and print one table",
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=None,
        help="evaluate only these methods (default: SEIHAI, or all of them with --compare)",
    )
    parser.add_argument(
        "--gate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="past the paper: cap the scheduler of SEIHAI (7 agents), SEIHAI (iron search) and "
        "SEIHAI (gated) at the furthest phase whose division event the episode's sparse rewards "
        "have paid",
    )
    parser.add_argument(
        "--gate-patience",
        type=cli.fraction,
        default=0.95,
        help="the gate opens for an env that has spent this quantile of the demos' lengths of its "
        "phase in it (0: only the reward opens it)",
    )
    parser.add_argument(
        "--hand-over-confidence",
        type=cli.fraction,
        default=0.9,
        help="SEIHAI (gated) moves an env to another phase, and SEIHAI (iron search) into "
        "CraftStonePickaxe or back to ChopTree, only when the scheduler gives that phase at least "
        "this probability (0: on the argmax, as the other hierarchies)",
    )
    parser.add_argument(
        "--return-patience",
        type=cli.fraction,
        default=0.95,
        help="the quantile over the demos of a hierarchy with bounded returns (ReturnRule): a "
        "step back waits until the current phase stalls this long, and a visit back ends after "
        "this quantile of the phase's length or vector changes (default 0.95; 0: steps back are "
        "unbounded)",
    )
    parser.add_argument(
        "--craft-cap-quantile",
        type=cli.fraction,
        default=1.0,
        help="the quantile over the demos of a hierarchy with capped crafts "
        "(seihai.crafting_caps): a greedy crafting agent takes each craft at most this quantile "
        "of the demos' uses of it in the phase, per visit (default 1: as often as any demo; 0: "
        "uncapped)",
    )
    parser.add_argument(
        "--shield",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="past the paper: SEIHAI (iron search) plays behind a shield (shield.py) fitted to its "
        "own episodes on training worlds, which it records first (--shield-episodes); off by "
        "default",
    )
    parser.add_argument(
        "--shield-episodes",
        type=cli.positive_int,
        default=None,
        help="episodes of the unshielded hierarchy recorded on training worlds for its shield "
        "(default: 400, or 8 with --quick; their env frames count in the training budget)",
    )
    parser.add_argument(
        "--env-id",
        type=cli.env_id,
        default=seihai.ENV_ID,
        help="the env played (sparse ObtainDiamond): a mineworld id, or "
        "MineRLObtainDiamondVectorObf-v0 with real MineRL data and minerl installed",
    )
    parser.add_argument(
        "--episodes",
        type=cli.positive_int,
        default=None,
        help="ObtainDiamond evaluation episodes, one per env (default: 200, or 8 with --quick)",
    )
    parser.add_argument(
        "--max-steps",
        type=cli.positive_int,
        default=None,
        help="step limit of each evaluation episode (default: the env's 6000, or 1000 with "
        "--quick)",
    )
    parser.add_argument(
        "--seeds",
        type=cli.seed,
        nargs="+",
        default=[1],
        help="training seeds: every component (and baseline) is trained and evaluated once per "
        "seed",
    )
    parser.add_argument(
        "--eval-seed",
        type=seihai.eval_seed,
        default="tuning",
        help="evaluation worlds (env i plays world eval-seed + i): tuning (every choice is made "
        "there), reporting (headline figures only) or an integer",
    )
    parser.add_argument(
        "--workers",
        type=cli.positive_int,
        default=1,
        help="local processes running the (seed, method) jobs in parallel",
    )
    parser.add_argument(
        "--ray-address",
        type=str,
        default=None,
        help="run the (seed, method) jobs as Ray tasks on this cluster ('local' starts one here; "
        "needs pip install -r requirements-ray.txt)",
    )
    parser.add_argument(
        "--bootstrap-samples",
        type=cli.positive_int,
        default=10_000,
        help="bootstrap resamples of the 95%% confidence intervals",
    )
    parser.add_argument(
        "--json", type=cli.output_file, default=None, help="also write the tables as JSON here"
    )
    parser.add_argument(
        "--capture-video",
        action="store_true",
        help=f"also film {video.EPISODES} SEIHAI episodes (fresh agents, the first evaluation "
        "worlds) into videos/<artifacts>-<hash>/hierarchy/, beside its runs/ (needs "
        "requirements-viz.txt)",
    )
    parser.add_argument(
        "--threads", type=cli.positive_int, default=2, help="torch CPU threads of each job"
    )
    parser.add_argument(
        "--device", type=seihai.torch_device, default="cpu", help="torch device of the agents"
    )
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.data_dir = args.data_dir or ("data_quick" if args.quick else "data")
    args.artifacts = args.artifacts or ("artifacts_quick" if args.quick else "artifacts")
    args.episodes = args.episodes if args.episodes is not None else (8 if args.quick else 200)
    args.shield_episodes = args.shield_episodes or (8 if args.quick else 400)
    args.max_steps = (
        args.max_steps
        if args.max_steps is not None
        else (1000 if args.quick else TASKS["ObtainDiamond"].max_episode_steps)
    )
    return args


# ------------------------------------------------------------------------------------- jobs
def seed_pipeline(args: argparse.Namespace, seed: int) -> Pipeline:
    """The pipeline of one training seed: ``--artifacts`` itself for a single seed, else its seed<k>
    subdirectory."""
    artifacts = (
        Path(args.artifacts) if len(args.seeds) == 1 else Path(args.artifacts) / f"seed{seed}"
    )
    return Pipeline(
        Path(args.data_dir),
        artifacts,
        args.quick,
        args.device,
        mineworld.minerl_compat.is_minerl_id(args.env_id),
        seed,
        args.threads,
    )


def scheduler_phases(
    pipeline: Pipeline, codebooks: seihai.Codebooks, scheduler_meta: dict[str, Any]
) -> seihai.PhasedTransitions:
    """The demos divided into phases as the hierarchy's scheduler divided them."""
    return seihai.phased_transitions(
        seihai.load_demos(str(pipeline.data_dir)),
        codebooks.log_threshold,
        codebooks.stone_threshold,
        scheduler_meta.get("iron_threshold"),
    )


def gate_patience(
    data: seihai.PhasedTransitions, n_phases: int, quantile: float
) -> np.ndarray | None:
    """The gate's patience (seihai.phase_patience); None (no patience) at quantile 0."""
    return None if quantile == 0 else seihai.phase_patience(data, n_phases, quantile)


def return_rule(data: seihai.PhasedTransitions, n_phases: int, quantile: float) -> ReturnRule:
    """The ReturnRule of the demos ``data`` at ``quantile``."""
    return ReturnRule(
        seihai.phase_patience(data, n_phases, quantile),
        seihai.phase_changes(data, n_phases, quantile),
        seihai.phase_stalls(data, n_phases, quantile),
    )


def method_components(pipeline: Pipeline, method: str) -> list[tuple[Component, tuple[str, ...]]]:
    """(component, extra flags) for each artifact a method plays: a hierarchy's agents and
    scheduler, a baseline's network (flat SQIL on the env frames of this pipeline's ChopTree), none
    for random actions."""
    if method in HIERARCHIES:
        spec = HIERARCHIES[method]
        return [(c, ()) for c in (*spec.agents, spec.scheduler)]
    if method == "random":
        return []
    component = BASELINES[method]
    budget = ("--total-steps", str(pipeline.choptree_frames())) if component is FLAT_SQIL else ()
    # flat BC (iron) takes its iron vocabulary from craft_iron.pt, made first
    first = [(CRAFT_IRON, ())] if component is FLAT_BC_IRON else []
    return [*first, (component, budget)]


def method_definition(method: str, args: argparse.Namespace) -> dict[str, str]:
    """What ``method`` means in this run, for its results file: its HierarchySpec (or baseline
    component) and the hand-over flags, and a hash of both, so that one name never hides two
    compositions."""
    spec = HIERARCHIES.get(method, BASELINES.get(method, method))
    rules = {
        "gate": args.gate,
        "gate_patience": args.gate_patience,
        "hand_over_confidence": args.hand_over_confidence,
        "return_patience": args.return_patience,
        "craft_cap_quantile": args.craft_cap_quantile,
        "shield": args.shield,
    }
    definition = f"{spec!r} {rules!r}"
    return {"definition": definition, "hash": seihai.hash_strings([definition])[:12]}


def shielded(args: argparse.Namespace, method: str) -> bool:
    """Whether ``method`` plays behind its shield in this run."""
    return method in HIERARCHIES and HIERARCHIES[method].shielded and args.shield


def hierarchy_maker(
    pipeline: Pipeline,
    args: argparse.Namespace,
    spec: HierarchySpec,
    codebooks: seihai.Codebooks,
    scheduler_meta: dict[str, Any],
) -> Callable[..., Hierarchy]:
    """``make(shield=None)``: a fresh Hierarchy of ``spec`` (agents loaded anew) with this run's
    hand-over rules."""
    gated = args.gate and spec.gated
    bounded = spec.returns and args.return_patience > 0
    capped = bool(spec.capped) and args.craft_cap_quantile > 0
    data = (
        scheduler_phases(pipeline, codebooks, scheduler_meta)
        if gated or bounded or capped
        else None
    )
    n_phases = len(spec.agents)
    patience = gate_patience(data, n_phases, args.gate_patience) if gated else None
    returns = return_rule(data, n_phases, args.return_patience) if bounded else None
    confidence = args.hand_over_confidence if spec.confident else 0.0

    def load_agents() -> list[Any]:
        agents = [pipeline.load(c) for c in spec.agents]
        for phase in spec.capped if capped else ():
            caps = seihai.crafting_caps(
                data, phase, agents[phase].centroids, args.craft_cap_quantile
            )
            agents[phase].cap_uses(caps)
        return agents

    def make(shield: Any = None) -> Hierarchy:
        return Hierarchy(
            pipeline.load(spec.scheduler),
            load_agents(),
            gated,
            patience,
            confidence,
            spec.confident,
            spec.pinned,
            shield,
            returns,
        )

    return make


def ensure_shield(
    pipeline: Pipeline,
    args: argparse.Namespace,
    method: str,
    codebooks: seihai.Codebooks,
    metas: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """The shield's metadata, making what is missing first: the rollouts (record_endings: the
    unshielded hierarchy's ``--shield-episodes`` episodes on this seed's training worlds, recorded
    again when its agents, the codebooks or the episodes' number or length change), then the
    shield fitted to them."""
    spec, path = HIERARCHIES[method], pipeline.artifacts / ENDINGS
    wanted = {
        "codebook_fingerprint": codebooks.fingerprint,
        "method": method,
        "agents_fingerprint": seihai.hash_strings(
            [json.dumps(metas[c.name], sort_keys=True, default=str) for c in spec.agents]
            + [json.dumps(metas[spec.scheduler.name], sort_keys=True, default=str)]
        ),
        "worlds": seihai.HIERARCHY_TRAINING_WORLDS + 10_000 * pipeline.seed,
        "max_steps": args.max_steps,
        "hand_over": [args.gate, args.gate_patience, args.hand_over_confidence]
        + ([args.return_patience] if spec.returns else [])
        + ([args.craft_cap_quantile] if spec.capped else []),
    }
    try:
        recorded = shield.load_rollouts(path)[1]
        seihai.check_provenance(recorded, {**wanted, "episodes": args.shield_episodes}, path)
    except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
        print(f"rollouts missing or unusable, recording them: {why}")
        make = hierarchy_maker(pipeline, args, spec, codebooks, metas[spec.scheduler.name])
        seihai.seed_everything(pipeline.seed)
        recorded = pipeline.stage(
            f"record {method} (seed {pipeline.seed}) on training worlds",
            lambda: record_endings(
                make(),
                codebooks.discrete_actions,
                args.env_id,
                codebooks.meta["env_kwargs"],
                args.shield_episodes,
                args.max_steps,
                wanted["worlds"],
                path,
                wanted,
            ),
        )
    return pipeline.ensure(
        SHIELD, codebooks, expect={"rollouts_fingerprint": recorded["fingerprint"]}
    )


def ensure_method(
    pipeline: Pipeline, args: argparse.Namespace, method: str, codebooks: seihai.Codebooks
) -> dict[str, dict[str, Any]]:
    """The metadata of every artifact ``method`` plays (its shield's too, in a shielded run), by
    component name, making the missing ones first."""
    metas = {
        c.name: pipeline.ensure(c, codebooks, *flags)
        for c, flags in method_components(pipeline, method)
    }
    if shielded(args, method):
        metas[SHIELD.name] = ensure_shield(pipeline, args, method, codebooks, metas)
    return metas


def train_seed(
    args: argparse.Namespace, seed: int, methods: tuple[str, ...], cwd: str | None = None
) -> list[dict[str, Any]]:
    """Make every artifact ``methods`` need for one training seed, one after another, and return the
    stages. main runs one such job per seed before any evaluation, so no two processes ever train
    the same artifact (the hierarchies of a seed share agents, such as the paper's ChopTree)."""
    if cwd is not None:
        os.chdir(cwd)
    pipeline = seed_pipeline(args, seed)
    codebooks = pipeline.codebooks()
    torch.set_num_threads(args.threads)
    for method in methods:
        ensure_method(pipeline, args, method, codebooks)
    return pipeline.stages


def run_job(
    args: argparse.Namespace, seed: int, method: str, cwd: str | None = None
) -> dict[str, Any]:
    """One (seed, method) job: make the method's artifacts for this seed if missing (main has made
    them with train_seed), then evaluate it on the evaluation worlds. Returns evaluate()'s result
    plus the env frames its training used and the job's stages. ``cwd``: the directory the relative
    paths (data, artifacts, runs/) are relative to, for a job running in another process."""
    if cwd is not None:
        os.chdir(cwd)
    pipeline = seed_pipeline(args, seed)
    codebooks = pipeline.codebooks()
    torch.set_num_threads(args.threads)
    env_kwargs = codebooks.meta["env_kwargs"]
    extra: dict[str, Any] = {}
    metas = ensure_method(pipeline, args, method, codebooks)
    if method in HIERARCHIES:
        spec = HIERARCHIES[method]
        make = hierarchy_maker(pipeline, args, spec, codebooks, metas[spec.scheduler.name])

        def hierarchy() -> Hierarchy:
            return make(pipeline.load(SHIELD) if shielded(args, method) else None)

        policy = hierarchy()
        frames = {name: env_frames(meta) for name, meta in metas.items()}
        extra["env_frames"] = {**frames, "total": sum(frames.values())}
    elif method == "random":
        policy = seihai.RandomCodebookPolicy(codebooks.flat_actions, seed)
        extra["env_frames"] = {"total": 0}
    else:
        policy = pipeline.load(BASELINES[method])
        extra["env_frames"] = {"total": sum(env_frames(meta) for meta in metas.values())}
    seihai.seed_everything(seed)
    result = pipeline.stage(
        f"evaluate {method} (seed {seed})",
        lambda: evaluate(
            policy, args.env_id, env_kwargs, args.episodes, args.max_steps, args.eval_seed
        ),
    )
    if method in HIERARCHIES:
        if not spec.seven_rows:
            result.update(table3(result["milestones"], result["scores"], paper=True))
        result["agent_steps"] = dict(zip(seihai.PHASES, policy.phase_steps.tolist()))
        if policy.shield is not None:
            result["shield_replaced"] = policy.shield.replaced
    # fresh agents: filming neither depends on nor changes the play
    if method in HIERARCHIES and args.capture_video:
        result["videos"] = pipeline.stage(
            f"film {method} (seed {seed})",
            lambda: video.record_hierarchy_episodes(
                hierarchy(),
                args.env_id,
                env_kwargs,
                video.EPISODES,
                args.max_steps,
                args.eval_seed,
                Path("videos") / pipeline.run_prefix / spec.films,
            ),
        )
    return {**result, **extra, "training_seed": seed, "stages": pipeline.stages}


def run_jobs(
    args: argparse.Namespace, function: Callable[..., Any], jobs: list[tuple[Any, ...]]
) -> list[Any]:
    """``function(args, *job)`` for each job (train_seed's or run_job's), here one after another, in
    ``--workers`` local processes, or as Ray tasks."""
    if args.ray_address:
        import ray  # optional: requirements-ray.txt

        if not ray.is_initialized():
            ray.init(address=None if args.ray_address == "local" else args.ray_address)
        # Each task imports this project and resolves paths as the driver does: on a cluster, every
        # node needs the project at the same path and the data and artifacts on a shared filesystem.
        here = str(Path(__file__).resolve().parent)
        remote_job = ray.remote(function).options(
            num_cpus=args.threads, runtime_env={"env_vars": {"PYTHONPATH": here}}
        )
        return ray.get([remote_job.remote(args, *job, os.getcwd()) for job in jobs])
    if args.workers > 1:
        # fresh interpreters: no forked torch thread pools
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            return list(pool.map(function, [args] * len(jobs), *zip(*jobs)))
    return [function(args, *job) for job in jobs]


# ------------------------------------------------------------------------------------- statistics
def interquartile_mean(scores: np.ndarray) -> float:
    """The mean of the middle half of the scores (rliable's IQM: a quarter trimmed from each
    end)."""
    return float(scipy.stats.trim_mean(np.asarray(scores, dtype=np.float64), 0.25))


def bootstrap_ci(
    per_seed: list[np.ndarray],
    statistic: Any,
    samples: int,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """95% percentile interval of ``statistic`` (of the pooled episode scores) under a two-level
    bootstrap: resample the training seeds, then each drawn seed's episodes, so the interval holds
    both the seed-to-seed and the world-to-world variation (scipy.stats.bootstrap resamples one
    level only)."""
    values = np.empty(samples)
    for b in range(samples):
        seeds = rng.integers(len(per_seed), size=len(per_seed))
        values[b] = statistic(
            np.concatenate(
                [per_seed[s][rng.integers(len(per_seed[s]), size=len(per_seed[s]))] for s in seeds]
            )
        )
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def summarize(per_seed: dict[int, dict[str, Any]], samples: int, seed: int = 0) -> dict[str, Any]:
    """Per method: each seed's mean score, the mean over seeds and the IQM over all episodes, each
    with a 95% bootstrap interval, and the mean over seeds of each agent's rate."""
    rng = np.random.default_rng(seed)
    summary = {}
    methods = [m for m in METHODS if all(m in results for results in per_seed.values())]
    for method in methods:
        scores = [
            np.asarray(results[method]["scores"], dtype=np.float64) for results in per_seed.values()
        ]
        rates = {
            goal: float(
                np.mean(
                    [
                        goal_rate(results[method]["milestones"], goal)
                        for results in per_seed.values()
                    ]
                )
            )
            for goal in AGENT_GOALS.values()
        }
        summary[method] = {
            "seed_means": [float(s.mean()) for s in scores],
            "mean": float(np.mean([s.mean() for s in scores])),
            "ci95": bootstrap_ci(scores, np.mean, samples, rng),
            "iqm": interquartile_mean(np.concatenate(scores)),
            "iqm_ci95": bootstrap_ci(scores, interquartile_mean, samples, rng),
            "rates": rates,
            "episodes": int(sum(len(s) for s in scores)),
            "env_frames": int(
                np.mean([results[method]["env_frames"]["total"] for results in per_seed.values()])
            ),
        }
    return summary


def format_summary(summary: dict[str, Any], seeds: list[int]) -> str:
    goals = list(AGENT_GOALS.values())
    lines = [
        f"{'Method':15s}{'Mean score [95% CI]':>26s}{'IQM [95% CI]':>24s}"
        + "".join(f"{g:>15s}" for g in goals)
        + f"{'Train frames':>14s}"
    ]
    for method, s in summary.items():
        lines.append(
            f"{method:15s}{s['mean']:9.2f} [{s['ci95'][0]:7.2f}, {s['ci95'][1]:7.2f}]"
            f"{s['iqm']:8.2f} [{s['iqm_ci95'][0]:6.2f}, {s['iqm_ci95'][1]:6.2f}]"
            + "".join(f"{_percent(s['rates'][g]):>15s}" for g in goals)
            + f"{s['env_frames']:14d}"
        )
    lines.append(
        f"{len(seeds)} training seed(s) {seeds}, "
        f"{summary[next(iter(summary))]['episodes'] // len(seeds)} episodes each; rates are means "
        "over seeds"
    )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Make what is missing, evaluate SEIHAI (and with --compare the baselines) once per training
    seed, print and return the tables."""
    start = time.time()
    setup = []
    for seed in args.seeds:  # the dataset, then each seed's codebooks: every job builds on them
        pipeline = seed_pipeline(args, seed)
        pipeline.ensure_dataset()
        codebooks = pipeline.codebooks()
        setup += pipeline.stages
    methods = (
        tuple(m for m in METHODS if m in args.methods)
        if args.methods
        else METHODS
        if args.compare
        else ("SEIHAI",)
    )
    # Every seed's artifacts first, one job per seed, so no two workers train the same one.
    setup += [
        stage
        for stages in run_jobs(args, train_seed, [(seed, methods) for seed in args.seeds])
        for stage in stages
    ]
    # Then the evaluations, the hierarchies' first: they are the longest, so --workers ends sooner.
    jobs = [
        (seed, method)
        for method in sorted(methods, key=lambda m: (m not in HIERARCHIES, m != "SEIHAI"))
        for seed in args.seeds
    ]
    per_seed: dict[int, dict[str, Any]] = {seed: {} for seed in args.seeds}
    for (seed, method), result in zip(jobs, run_jobs(args, run_job, jobs)):
        per_seed[seed][method] = result
    for seed, method in [(seed, m) for m in methods if m in HIERARCHIES for seed in args.seeds]:
        table = per_seed[seed][method]
        print(
            f"\nTable 3 ({method}, training seed {seed}, {args.episodes} episodes of at most "
            f"{args.max_steps} steps, worlds {args.eval_seed}+i):"
        )
        print(format_table3(table))
        print(
            f"{table['ended_early']} episodes ended before step {args.max_steps} without the "
            "diamond (in mineworld: died in lava)"
        )
        if "shield_replaced" in table:
            print(f"the shield replaced {table['shield_replaced']} actions")
        print(
            "steps each agent acted: "
            + ", ".join(f"{k} {v}" for k, v in table["agent_steps"].items())
        )
        print(
            "env frames used in training: "
            + ", ".join(f"{k} {v}" for k, v in table["env_frames"].items())
        )
    summary = summarize(per_seed, args.bootstrap_samples)
    print("\n" + format_summary(summary, args.seeds))
    stages = setup + [
        stage
        for results in per_seed.values()
        for r in results.values()
        for stage in r.pop("stages")
    ]
    result = {
        "record": {
            **seihai.run_record(args.threads),
            "data": {"data_dir": str(args.data_dir), **codebooks.meta["env_kwargs"]},
            "methods": {m: method_definition(m, args) for m in methods},
        },
        "summary": summary,
        "per_seed": {str(k): v for k, v in per_seed.items()},
        "seeds": args.seeds,
        "eval_seed": args.eval_seed,
        "episodes": args.episodes,
        "max_steps": args.max_steps,
        "stages": stages,
        "wall_seconds": time.time() - start,
    }
    print(
        "\nstages: "
        + ", ".join(f"{s['stage']} {s['wall_seconds']:.0f}s" for s in stages)
        + f"; total {result['wall_seconds']:.0f}s"
    )
    if args.json:
        seihai.write_json(args.json, result)
    return result


if __name__ == "__main__":
    cli.run(main, parse_args())
