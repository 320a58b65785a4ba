"""The action codebooks (paper: Method, "Action Discretization") and their I/O, the nearest
codebook action of a demo's action, and the policies that act over a codebook."""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mineworld.data import atomic_write
from seihai.artifacts import (
    ArtifactMismatchError,
    CorruptArtifactError,
    brief_error,
    check_provenance,
    hash_arrays,
    hash_strings,
)
from seihai.demos import PhasedTransitions, inventory_changed
from seihai.phases import PHASES
from seihai.rollout import EnvMemory

DEFAULT_CODEBOOKS = "artifacts/codebooks.npz"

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
            f"{path}: not readable as codebooks ({brief_error(err)}); the file is damaged or not "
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


def common_actions(
    actions: np.ndarray, trajectory: np.ndarray, n_actions: int, min_demo_share: float
) -> np.ndarray:
    """(n_actions,) bool: the codebook actions that at least ``min_demo_share`` of the demos in
    ``trajectory`` (each step's demo) take at least once among ``actions`` (codebook indices of one
    phase's steps); 0 marks none. A step every demo takes once in a phase (equipping the tool the
    phase needs) is a tiny share of its steps, and action_support can drop it on one key's data
    and not another's."""
    if min_demo_share <= 0 or not len(actions):
        return np.zeros(n_actions, dtype=bool)
    demos = np.unique(trajectory)
    taken = np.zeros((len(demos), n_actions), dtype=bool)
    taken[np.searchsorted(demos, trajectory), actions] = True
    return taken.mean(axis=0) >= min_demo_share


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
