"""The demo steps a search agent learns from (search_ore.py, and finetune_search.py's demo half):
one phase's steps of every demo, optionally only those near the phase's goal, with the povs in the
network's planes."""

from __future__ import annotations

import numpy as np

from seihai.codebooks import Codebooks, nearest_codebook_action
from seihai.demos import Demos, finished_phase, phased_transitions
from seihai.phases import COBBLESTONE, DIAMOND, IRON_ORE, LOG, PHASES
from seihai.rollout import grey

# The phases a search agent can play, and the dense reward bit of each one's goal.
SEARCH_GOALS = {
    "RandomSearch": IRON_ORE,
    "SearchDiamond": DIAMOND,
    "DigStone": COBBLESTONE,
    "ChopTree": LOG,
}


def frames_of(pov: np.ndarray, colour: bool) -> np.ndarray:
    """(N, 64, 64, 3) uint8 povs -> the network's (N, C, 64, 64) uint8 input: RGB planes with
    ``colour``, else the grey pov."""
    return np.ascontiguousarray(pov.transpose(0, 3, 1, 2)) if colour else grey(pov)[:, None]


def phase_demos(
    demos: Demos,
    codebooks: Codebooks,
    phase: int,
    before_goal: int = 0,
    colour: bool = False,
    required: bool = True,
    finished_only: bool = False,
) -> dict[str, np.ndarray]:
    """The ``phase`` steps of every ObtainDiamond demo (seven-phase split), or with
    ``before_goal`` only those at most that many steps before one of the phase's goal rewards in
    the dense demos: ``frames`` (N, C, 64, 64) uint8 povs (``frames_of``), ``action`` (N,)
    codebook indices and ``trajectory`` (N,) demo indices; ``phase_action`` and
    ``phase_trajectory`` the same of every step of the phase, near the goal or not. The povs of the
    demos that reach the phase are read once each, and only the kept steps' are held. No demo
    reaching the phase is an error where ``required``, else no rows. ``finished_only``: the finished
    demos' steps only."""
    thresholds = (codebooks.log_threshold, codebooks.stone_threshold, codebooks.iron_threshold)
    data = phased_transitions(demos, *thresholds)
    keep = data.phase == phase
    if finished_only:
        keep &= finished_phase(data, phase)[data.trajectory]
    in_phase = keep.copy()
    if before_goal:
        goal_bit = SEARCH_GOALS[PHASES[phase]]
        near = np.zeros_like(keep)
        for i, dense in enumerate(demos.dense_rewards):
            goal_steps = np.flatnonzero((np.rint(dense).astype(np.int64) & goal_bit) > 0)
            rows = np.flatnonzero(data.trajectory == i)
            # steps to the next goal reward at or after each step
            ahead = np.searchsorted(goal_steps, data.step[rows])
            later = np.append(goal_steps, np.iinfo(np.int64).max)[ahead]
            near[rows] = later - data.step[rows] <= before_goal
        keep &= near
    # every step of the phase labelled once: the kept steps' actions are a subset of them
    label = np.full(len(data.phase), -1, dtype=np.int64)
    label[in_phase] = nearest_codebook_action(
        data.action_vector[in_phase], codebooks.discrete_actions
    )
    frames, actions, trajectory = [], [], []
    for i in np.unique(data.trajectory[keep]):
        rows = np.flatnonzero((data.trajectory == i) & keep)
        frames.append(
            frames_of(demos.pipe.load_trajectory(data.names[i]).pov[data.step[rows]], colour)
        )
        actions.append(label[rows])
        trajectory.append(np.full(rows.size, i))
    if not frames:
        if required:
            raise ValueError(
                f"no demo under {demos.pipe.data_dir} reaches the {PHASES[phase]} phase; "
                "make a larger dataset"
            )
        frames = [np.zeros((0, 3 if colour else 1, 64, 64), np.uint8)]
        actions, trajectory = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    return {
        "frames": np.concatenate(frames),
        "action": np.concatenate(actions),
        "trajectory": np.concatenate(trajectory),
        "phase_action": label[in_phase],
        "phase_trajectory": data.trajectory[in_phase],
        "n_trajectories": len(data.names),
    }
