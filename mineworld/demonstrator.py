"""The scripted demonstrator (work in progress; interface fixed).

``play_episode`` plays one episode of a task in a fresh world with a randomly drawn human-like skill, acting
only through raw MineRL actions, and returns everything the dataset writer needs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Episode:
    """One demonstration. N steps: ``pov`` and ``obs_vector`` have N+1 rows (the last is the final
    observation), ``action_vector`` and the reward arrays N rows."""

    pov: np.ndarray  # (N+1, 64, 64, 3) uint8
    obs_vector: np.ndarray  # (N+1, 64) float32, VectorObf state under obf_key
    action_vector: np.ndarray  # (N, 64) float32, VectorObf encoding of the raw actions taken
    rewards: dict[str, np.ndarray]  # env name -> (N,) float32: "Treechop", or "ObtainDiamond" and "ObtainDiamondDense"
    success: bool  # the task's goal reached (64 logs / a diamond)
    meta: dict = field(default_factory=dict)  # world_seed, skill parameters, items obtained, ...


def play_episode(task: str, world_seed: int, skill_seed: int, obf_key: int = 0, texture_key: int = 0) -> Episode:
    """Play one demonstration of ``task`` ("Treechop" or "ObtainDiamond") in world ``world_seed``."""
    raise NotImplementedError
