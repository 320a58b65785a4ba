"""Wrappers for libraries that take only flat action spaces, such as Stable-Baselines3.

A VectorObf env's action is a Dict with one key, ``{"vector": Box(-1.05, 1.05, (64,))}``, and
Stable-Baselines3 accepts Box, Discrete, MultiDiscrete and MultiBinary action spaces only.
``BoxAction`` exposes the ``vector`` Box itself. It takes mineworld's VectorObf ids and real
MineRL's (``mineworld.make_env("MineRLTreechopVectorObf-v0")``, whose adapted spaces are the same
gymnasium Dicts). The observation ``{"pov", "vector"}`` is a Dict of Boxes, which SB3's
``MultiInputPolicy`` takes as it is.

    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    envs = make_vec_env("mineworld/TreechopVectorObf-v0", n_envs=4, wrapper_class=BoxAction)
    PPO("MultiInputPolicy", envs).learn(4096)
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces


class BoxAction(gymnasium.ActionWrapper):
    """A VectorObf env whose action space is its ``vector`` Box: ``step(a)`` sends
    ``{"vector": a}``, as float32 of shape (64,)."""

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        space = env.action_space
        if not (isinstance(space, spaces.Dict) and set(space.spaces) == {"vector"}):
            name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
            raise ValueError(
                f"{name}: BoxAction needs a VectorObf env, whose action space is "
                f"Dict('vector': Box); this one's is {space}"
            )
        self.action_space = space["vector"]

    def action(self, action: Any) -> dict[str, np.ndarray]:
        vector = np.asarray(action, dtype=self.action_space.dtype)
        if vector.shape != self.action_space.shape:
            raise ValueError(
                f"BoxAction: an action is one vector of shape {self.action_space.shape}, got shape "
                f"{vector.shape}"
            )
        return {"vector": vector}
