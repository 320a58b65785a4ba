"""The demos joined with their phase labels as flat transition arrays, and the demos' measures of
each phase (length, vector changes, stalls) that the hierarchy's hand-over rules learn from."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

import mineworld.data  # also registers the mineworld envs
from seihai.artifacts import hash_strings
from seihai.phases import (
    DIAMOND,
    OBTAIN_DIAMOND,
    OBTAIN_DIAMOND_DENSE,
    division_points,
    phase_labels,
)

# the obfuscated state is a deterministic function of the inventory: equal or changed
CHANGE_TOLERANCE = 1e-6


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
    dense_reward: np.ndarray  # (T,) int64, the dense reward of the step (its items' values)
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
    demos' pace, learned like the thresholds). The hierarchy's gate lets an env that has spent this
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


def load_demos(data_dir: str | None, required: bool = True) -> Demos:
    """Load the ObtainDiamond demos with both reward streams. The sparse and dense datasets hold the
    same trajectories; this checks that they do (names and observations) before joining them. A
    dataset without any is an error where ``required``."""
    sparse_pipe = mineworld.data.make(OBTAIN_DIAMOND, data_dir=data_dir)
    dense_pipe = mineworld.data.make(OBTAIN_DIAMOND_DENSE, data_dir=data_dir)
    names = list(sparse_pipe.get_trajectory_names())
    if names != list(dense_pipe.get_trajectory_names()):
        raise ValueError(
            f"{OBTAIN_DIAMOND} and {OBTAIN_DIAMOND_DENSE} under {data_dir} hold different "
            "trajectories; regenerate the dataset"
        )
    if not names and required:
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


def joined_fingerprint(fingerprints: list[str]) -> str:
    """One fingerprint for the data of several roots, in order: a single root's own fingerprint,
    so that an agent trained on one root records that root's."""
    return fingerprints[0] if len(fingerprints) == 1 else hash_strings(fingerprints)


def phased_transitions(
    demos: Demos, log_threshold: int, stone_threshold: int, iron_threshold: int | None = None
) -> PhasedTransitions:
    """Label every demo transition with the phase of its observation t: one of the paper's five, or
    of all seven ``PHASES`` with an ``iron_threshold`` (see division_points)."""
    tr = demos.transitions
    phase = np.zeros(len(tr["step"]), dtype=np.int64)
    dense = np.zeros(len(tr["step"]), dtype=np.int64)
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
        dense[where] = np.rint(demos.dense_rewards[i][tr["step"][where]])
    return PhasedTransitions(
        obs_vector=np.asarray(tr["obs_vector"], dtype=np.float32),
        action_vector=np.asarray(tr["action_vector"], dtype=np.float32),
        next_obs_vector=np.asarray(tr["next_obs_vector"], dtype=np.float32),
        trajectory=np.asarray(tr["trajectory"], dtype=np.int64),
        step=np.asarray(tr["step"], dtype=np.int64),
        phase=phase,
        changed=inventory_changed(tr["obs_vector"], tr["next_obs_vector"]),
        dense_reward=dense,
        names=demos.names,
        points=points,
    )


def finished_phase(data: PhasedTransitions, phase: int) -> np.ndarray:
    """(n_trajectories,) bool: whether each demo finished ``phase`` (an index into its division
    points' phases), that is reached the next phase's division point, or for the phase after the
    last point got the diamond."""
    if not data.names:
        return np.zeros(0, dtype=bool)
    points = np.array([data.points[name] for name in data.names], dtype=np.int64)
    if phase < points.shape[1]:
        # a point never reached is the demo's observation count (transitions + 1)
        return points[:, phase] <= np.bincount(data.trajectory, minlength=len(data.names))
    won = np.zeros(len(data.names), dtype=bool)
    won[data.trajectory[(data.dense_reward & DIAMOND) > 0]] = True
    return won


def split_trajectories(n_trajectories: int, validation_fraction: float, seed: int) -> np.ndarray:
    """(n,) bool, True for validation demos: whole demos are held out, so validation states are
    unseen."""
    rng = np.random.default_rng(seed)
    n_val = int(round(validation_fraction * n_trajectories))
    n_val = min(max(n_val, 1 if n_trajectories > 1 else 0), n_trajectories - 1)
    is_val = np.zeros(n_trajectories, dtype=bool)
    is_val[rng.permutation(n_trajectories)[:n_val]] = True
    return is_val
