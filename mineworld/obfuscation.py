"""VectorObf: MineRL 2020's obfuscated vectors, keyed by ``obf_key``.

Raw actions are laid out as MineRL's 49 features (a two-way one-hot per key, camera / 180, a one-hot
per enum) and raw state as 30 features (18 log-scaled inventory counts, a 9-way mainhand type
one-hot, damage, maxDamage, remaining durability). A seeded orthonormal 64 x F matrix mixes every
feature into every dimension and a tanh squashes the result into the box: continuous, entangled, and
exactly invertible. Decoding is total: any vector in the action box decodes (projection, then argmax
per one-hot group) to a valid raw action.
"""

from __future__ import annotations

import numpy as np
from threadpoolctl import ThreadpoolController

from mineworld import items as T
from mineworld.rules import RawActions

ACTION_LOW, ACTION_HIGH = -1.05, 1.05
OBS_LOW, OBS_HIGH = -1.2, 1.2
ACTION_FEATURES = 2 * len(T.KEYS) + 2 + sum(len(v) for v in T.ENUMS.values())  # 49
STATE_FEATURES = T.N_INVENTORY + len(T.MAINHAND) + 3  # 30
_COUNT_SCALE = np.log1p(64.0)  # a stack of 64 maps to 1
_DAMAGE_SCALE = 250.0  # the largest maxDamage
_SQUASH = 0.5  # keeps tanh away from saturation, so decoding stays precise
# numpy's BLAS, which runs the mixing products. They are small (envs x 64 by 64 x 64), yet at the
# evaluations' 200 envs BLAS splits them over threads of its own, which then wait for the cores the
# caller's torch threads hold; on one thread the product is the same, bit for bit.
_NUMPY_BLAS = ThreadpoolController().select(user_api="blas")


def _one_thread_product(features: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``features @ matrix`` on one BLAS thread."""
    with _NUMPY_BLAS.limit(limits=1):
        return features @ matrix


def _mixing(obf_key: int, features: int, salt: int) -> np.ndarray:
    gaussian = np.random.default_rng([obf_key, salt]).standard_normal((64, 64))
    q, r = np.linalg.qr(gaussian)
    return (q * np.sign(np.diag(r)))[:, :features]  # orthonormal columns: decode is the transpose


class Obfuscator:
    """Encoder and decoder of one obfuscation key; world internals, tests and named diagnostics
    only."""

    def __init__(self, obf_key: int):
        self.obf_key = int(obf_key)
        self.action_matrix = _mixing(self.obf_key, ACTION_FEATURES, 1)
        self.state_matrix = _mixing(self.obf_key, STATE_FEATURES, 2)
        sizes = [2] * len(T.KEYS) + [2] + [len(v) for v in T.ENUMS.values()]
        self._starts = np.cumsum([0] + sizes)[:-1]

    # ------------------------------------------------------------------ actions
    def action_features(self, act: RawActions) -> np.ndarray:
        b = act.keys.shape[0]
        f = np.zeros((b, ACTION_FEATURES), dtype=np.float64)
        keys = act.keys.astype(np.int64)
        cols = 2 * np.arange(len(T.KEYS))[None, :] + keys
        f[np.arange(b)[:, None], cols] = 1.0
        start = 2 * len(T.KEYS)
        f[:, start : start + 2] = np.clip(act.camera, -180, 180) / 180.0
        start += 2
        for name, values in T.ENUMS.items():
            f[np.arange(b), start + getattr(act, name)] = 1.0
            start += len(values)
        return f

    def encode_action(self, act: RawActions) -> np.ndarray:
        """Raw actions -> (B, 64) float32 vectors in [-1.05, 1.05]."""
        mixed = _one_thread_product(self.action_features(act), self.action_matrix.T)
        return (ACTION_HIGH * np.tanh(_SQUASH * mixed)).astype(np.float32)

    def decode_action(self, vector: np.ndarray) -> RawActions:
        """(B, 64) vectors anywhere in the box (clipped to it) -> valid raw actions."""
        v = np.clip(np.asarray(vector, dtype=np.float64), ACTION_LOW, ACTION_HIGH) / ACTION_HIGH
        f = _one_thread_product(
            np.arctanh(np.clip(v, -1 + 1e-7, 1 - 1e-7)) / _SQUASH, self.action_matrix
        )
        n = len(T.KEYS)
        keys = f[:, 1 : 2 * n : 2] > f[:, 0 : 2 * n : 2]
        camera = np.clip(f[:, 2 * n : 2 * n + 2] * 180.0, -180, 180).astype(np.float32)
        enums, start = {}, 2 * n + 2
        for name, values in T.ENUMS.items():
            enums[name] = f[:, start : start + len(values)].argmax(axis=1)
            start += len(values)
        return RawActions(keys=keys, camera=camera, **enums)

    # ------------------------------------------------------------------ state
    def state_features(
        self, inventory: np.ndarray, mainhand: np.ndarray, damage: np.ndarray
    ) -> np.ndarray:
        b = inventory.shape[0]
        f = np.zeros((b, STATE_FEATURES), dtype=np.float64)
        f[:, : T.N_INVENTORY] = np.log1p(inventory[:, : T.N_INVENTORY]) / _COUNT_SCALE
        f[np.arange(b), T.N_INVENTORY + mainhand] = 1.0
        max_damage = T.MAX_DAMAGE[mainhand]
        f[:, -3] = damage / _DAMAGE_SCALE
        f[:, -2] = max_damage / _DAMAGE_SCALE
        f[:, -1] = (max_damage - damage) / _DAMAGE_SCALE
        return f

    def encode_state(
        self, inventory: np.ndarray, mainhand: np.ndarray, damage: np.ndarray
    ) -> np.ndarray:
        """Inventory (B, >=18) counts, mainhand type (B,), its damage (B,) -> (B, 64) float32 in
        [-1.2, 1.2]."""
        mixed = _one_thread_product(
            self.state_features(inventory, mainhand, damage), self.state_matrix.T
        )
        return (OBS_HIGH * np.tanh(_SQUASH * mixed)).astype(np.float32)

    def decode_state(self, vector: np.ndarray) -> dict[str, np.ndarray]:
        """Inverse of ``encode_state`` (diagnostics and tests): inventory (B, 18), mainhand, damage,
        maxDamage."""
        v = np.clip(np.asarray(vector, dtype=np.float64) / OBS_HIGH, -1 + 1e-7, 1 - 1e-7)
        f = _one_thread_product(np.arctanh(v) / _SQUASH, self.state_matrix)
        inventory = np.rint(np.expm1(np.maximum(f[:, : T.N_INVENTORY], 0) * _COUNT_SCALE)).astype(
            np.int64
        )
        mainhand = f[:, T.N_INVENTORY : T.N_INVENTORY + len(T.MAINHAND)].argmax(axis=1)
        return {
            "inventory": inventory,
            "mainhand": mainhand,
            "damage": np.rint(f[:, -3] * _DAMAGE_SCALE).astype(np.int64),
            "maxDamage": np.rint(f[:, -2] * _DAMAGE_SCALE).astype(np.int64),
        }
