"""The hierarchy's policy (paper: Method): the scheduler picks each env's phase from its observation
and that phase's agent acts; past the paper, the hand-over rules that hold the scheduler to what
the rewards and the demos show."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

import seihai
from hierarchy.milestones import GATE_COLUMNS, REWARD_BITS, reward_column, reward_counts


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
    logs) can keep the scheduler sure of ChopTree for the rest of the episode.

    ``stall_returns`` (past the paper, with ``returns``): an env that stalls in one of these phases
    (its vector unchanged for as long as the demos ever go without a change there) goes back to the
    phase before it for a visit, whatever the scheduler says, and the visit ends as any visit back
    does. Off the demos' inventories the scheduler can hand an env to a crafting phase one
    material short (CraftIronPickaxe with two iron ores of the three), and the crafting agent
    cannot make up for it; the phase before it gathers the material.

    ``counted`` (past the paper): (phase, detector, threshold) triples. The phase begins where a
    count of events reaches a learned threshold that the sparse rewards do not show
    (CraftIronPickaxe at the iron threshold's iron ores: they pay the first ore only).
    ``detector(previous, current)`` says which of an env's steps were such an event
    (hierarchy.events, learned from the dense demos), and an env the scheduler keeps in the phase
    before it, once its episode has counted ``threshold`` events, is handed to the phase. Off the
    demos' inventories (over a hundred cobblestones, where the default data's demonstrators carry at
    most 40 in the iron search) the scheduler can keep an env that holds the threshold's ores in
    the iron search for the rest of its episode. The count begins on the step the sparse rewards
    pay the event (``detector.reward_bit``) for the first time: off the demos a change no demo
    shows (a pickaxe taken in hand from an empty one) can look like the event to the detector, and
    before that payment no step is one. ``held``: counted phases an env enters at its count and not
    before: an env the scheduler hands on to one while its count is under the threshold stays in
    the phase before it (off the demos' inventories the scheduler can hand an env to
    CraftIronPickaxe with one or two iron ores, where it stalls for the rest of its episode)."""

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
        stall_returns: tuple[int, ...] = (),
        counted: tuple[tuple[int, Callable[[np.ndarray, np.ndarray], np.ndarray], int], ...] = (),
        held: tuple[int, ...] = (),
    ):
        self.scheduler, self.agents, self.gated, self.patience = scheduler, agents, gated, patience
        self.shield, self.returns = shield, returns
        if stall_returns and (returns is None or not all(p >= 1 for p in stall_returns)):
            raise ValueError(
                f"stall returns {stall_returns}: need the ReturnRule, and a phase before each"
            )
        self.stall_returns = np.isin(np.arange(len(agents)), stall_returns)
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
        if not all(1 <= phase < len(agents) for phase, _, _ in counted):
            raise ValueError(
                f"counted phases {[c[0] for c in counted]}: each needs a phase before it"
            )
        if not set(held) <= {phase for phase, _, _ in counted}:
            raise ValueError(f"held phases {held}: each must be a counted phase")
        self.counted, self.held = counted, held
        # (len(counted),) the column of ``memory["paid"]`` of each counted event's reward
        self.counted_columns = np.array(
            [reward_column(detector.reward_bit) for _, detector, _ in counted], np.int64
        )
        # each env's phase at its last step (-1: none yet), its steps in that phase, its sparse
        # payments this episode, the furthest phase its patience opened and the observation vector
        # it last acted on; with ``returns``: its furthest phase, its vector changes in its current
        # phase, its steps since the vector last changed and the phase a stall sent it back to (-1:
        # none); with ``counted``: its events so far
        self.memory = seihai.EnvMemory(
            phase=np.int64(-1),
            steps=np.int64(0),
            paid=np.zeros(len(REWARD_BITS), dtype=np.int64),
            opened=np.int64(0),
            vector=np.zeros(64, np.float32),
            furthest=np.int64(-1),
            changes=np.int64(0),
            stalled=np.int64(0),
            sent_back=np.int64(-1),
            events=np.zeros(len(counted), dtype=np.int64),
        )
        # env steps each agent acted and the calls it acted them in (diagnostics: the mean rows
        # of an agent's network pass, which its cost per row depends on)
        self.phase_steps = np.zeros(len(agents), dtype=np.int64)
        self.phase_calls = np.zeros(len(agents), dtype=np.int64)

    def observe_reward(self, reward: np.ndarray, env_ids: np.ndarray) -> None:
        """Count the sparse rewards the envs ``env_ids`` were just paid (the rollout calls this
        after each step, after ``act`` for the same envs); only the gate, the pins and the counted
        hand-overs read them, so a hierarchy with none of them keeps no count."""
        if self.gated or self.pinned_phases or self.counted:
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

    def count_events(
        self, rows: np.ndarray, fresh: np.ndarray, phase: np.ndarray, vector: np.ndarray
    ) -> np.ndarray:
        """``phase`` with the counted hand-overs: each env's events since the sparse rewards first
        paid one are counted, and an env wanted in the phase before a counted phase whose count has
        reached its threshold goes to the counted phase; one wanted in a held phase whose count has
        not stays in the phase before it."""
        events, previous = self.memory["events"], self.memory["vector"][rows]
        paid = self.memory["paid"][rows][:, self.counted_columns] > 0
        for k, (counted_phase, detector, threshold) in enumerate(self.counted):
            events[rows, k] += ~fresh & paid[:, k] & detector(previous, vector)
            reached = events[rows, k] >= threshold
            phase = np.where((phase == counted_phase - 1) & reached, counted_phase, phase)
            if counted_phase in self.held:
                phase = np.where((phase == counted_phase) & ~reached, counted_phase - 1, phase)
        return phase

    def end_visits(
        self, rows: np.ndarray, fresh: np.ndarray, phase: np.ndarray, vector: np.ndarray
    ) -> np.ndarray:
        """``phase`` with the ReturnRule applied: a step back waits for the current phase to
        stall, and a visit to an earlier phase than the env's furthest that has run its course
        goes back to the furthest."""
        rule, memory = self.returns, self.memory
        current = memory["phase"][rows]
        changed = ~fresh & seihai.inventory_changed(memory["vector"][rows], vector)
        memory["changes"][rows] += changed
        memory["stalled"][rows] = np.where(changed, 0, memory["stalled"][rows] + 1)
        was = np.maximum(current, 0)
        busy = (current >= 0) & (phase < current) & (memory["stalled"][rows] < rule.stalls[was])
        phase = np.where(busy, current, phase)
        furthest = memory["furthest"][rows]
        spent = (
            (current >= 0)
            & (current < furthest)
            & (
                (memory["steps"][rows] >= rule.steps[was])
                | (memory["changes"][rows] >= rule.changes[was])
            )
        )
        phase = np.where(spent, np.maximum(phase, furthest), phase)
        if self.stall_returns.any():
            sent_back = np.where(spent, -1, memory["sent_back"][rows])
            stuck = (
                (current >= 0)
                & self.stall_returns[was]
                & (sent_back < 0)
                & (memory["stalled"][rows] >= rule.stalls[was])
            )
            sent_back = np.where(stuck, current - 1, sent_back)
            memory["sent_back"][rows] = sent_back
            phase = np.where(sent_back >= 0, sent_back, phase)
        memory["furthest"][rows] = np.maximum(furthest, phase)
        return phase

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        rows, fresh = self.memory.rows(len(obs["vector"]), reset_mask, env_ids)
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
        if self.counted:
            phase = self.count_events(rows, fresh, phase, obs["vector"])
        if self.returns is not None:
            phase = self.end_visits(rows, fresh, phase, obs["vector"])
        self.memory["vector"][rows] = obs["vector"]
        # a new episode (phase -1) is handed to its first agent afresh
        handed_over = phase != self.memory["phase"][rows]
        self.memory["steps"][rows] = np.where(handed_over, 1, self.memory["steps"][rows] + 1)
        if self.returns is not None:
            for counter in (self.memory["changes"], self.memory["stalled"]):
                counter[rows] = np.where(handed_over, 0, counter[rows])
        action = np.zeros((len(phase), 64), dtype=np.float32)
        for p in np.unique(phase):
            mine = np.flatnonzero(phase == p)
            action[mine] = self.agents[p].act(
                seihai.take_rows(obs, mine), handed_over[mine], rows[mine]
            )
            self.phase_calls[p] += 1
        self.memory["phase"][rows] = phase
        self.phase_steps += np.bincount(phase, minlength=len(self.agents))
        return action if self.shield is None else self.shield(obs, action)
