"""One way to build envs of either world: ``make_env`` and ``make_vec_env`` take mineworld or MineRL
ids.

mineworld ids (``mineworld/ObtainDiamondVectorObf-v0``) build the native envs. MineRL ids
(``MineRLObtainDiamondVectorObf-v0``) build the real ``minerl`` env, which speaks the old gym API
(``reset() -> obs``; ``step -> obs, reward, done, info`` with ``info["TimeLimit.truncated"]``),
through ``OldGymAdapter``. ``minerl`` is not a dependency (it needs Java and Minecraft); MineRL ids
without it raise a clear error. ``make_data_vec_env`` is what the agent scripts call: a vector env
of either world that matches a dataset.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, VectorEnv

from mineworld.registration import ENV_IDS


def is_minerl_id(env_id: str) -> bool:
    """True for real MineRL ids (``MineRL...-v0``), False for mineworld's (``mineworld/...-v0``)."""
    return env_id.startswith("MineRL")


def make_env(env_id: str, max_episode_steps: int | None = None, **kwargs: Any) -> gymnasium.Env:
    """A single gymnasium env, cut at ``max_episode_steps`` in both worlds. mineworld ids take
    mineworld's kwargs (``obf_key``, ``texture_key``, ...); MineRL ids take no others (MineRL fixes
    its own obfuscation and textures) and get a ``TimeLimit`` within MineRL's own."""
    if not is_minerl_id(env_id):
        return gymnasium.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
    if kwargs:
        raise TypeError(
            f"{env_id} takes no kwargs but max_episode_steps, got {sorted(kwargs)}: MineRL's env "
            f"fixes its obfuscation and textures itself"
        )
    env = OldGymAdapter(_make_minerl(env_id))
    return gymnasium.wrappers.TimeLimit(env, max_episode_steps) if max_episode_steps else env


def make_vec_env(env_id: str, num_envs: int, **kwargs: Any) -> VectorEnv:
    """A vector env with same-step autoreset in both worlds (finished episodes' last observations in
    ``info["final_obs"]``, gymnasium's object array). ``reset(seed=s)`` seeds env i with ``s + i``
    in both. mineworld ids use the native batched env; MineRL ids run one adapted minerl env per
    process."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r}: an env batch needs a whole number of envs >= 1")
    if not is_minerl_id(env_id):
        return gymnasium.make_vec(
            env_id,
            num_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            **kwargs,
        )
    make_one = functools.partial(make_env, env_id, **kwargs)
    return AsyncVectorEnv([make_one] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)


def make_data_vec_env(
    env_id: str,
    num_envs: int,
    env_kwargs: Mapping[str, Any],
    max_episode_steps: int | None = None,
    start_inventory: Mapping[str, int] | None = None,
    start_equipped: str | None = None,
) -> VectorEnv:
    """``make_vec_env`` for an env that must match a dataset: ``env_kwargs`` is the data's
    (``pipeline.env_kwargs``). A mineworld id gets the data's obfuscation and texture keys; a MineRL
    id needs MineRL data (which records no keys: MineRL's env fixes its own). Starting an episode
    holding items is mineworld's alone."""
    # mineworld data records its keys, MineRL data does not
    from_minerl = "obf_key" not in env_kwargs
    if (start_inventory or start_equipped) and (from_minerl or is_minerl_id(env_id)):
        raise ValueError(
            f"{env_id} with data of {env_kwargs.get('env_id')}: a MineRL episode cannot start "
            "holding items, so phase-start evaluations need mineworld data (pass --eval-episodes 0 "
            "on MineRL)"
        )
    if is_minerl_id(env_id) != from_minerl:
        raise ValueError(
            f"env {env_id} does not match the data, which was made by {env_kwargs.get('env_id')}: "
            f"use a {'MineRL' if from_minerl else 'mineworld'} env id"
        )
    if is_minerl_id(env_id):
        return make_vec_env(env_id, num_envs, max_episode_steps=max_episode_steps)
    return make_vec_env(
        env_id,
        num_envs,
        obf_key=env_kwargs["obf_key"],
        texture_key=env_kwargs["texture_key"],
        max_episode_steps=max_episode_steps,
        start_inventory=start_inventory,
        start_equipped=start_equipped,
    )


class OldGymAdapter(gymnasium.Env):
    """A gymnasium env over an old-gym env such as minerl's: ``reset(seed=)`` calls the old
    ``seed()``, ``done`` splits into terminated and truncated by ``info["TimeLimit.truncated"]``
    (how gym's TimeLimit marks a time-out), and observations are cast to the converted spaces'
    dtypes."""

    metadata = {"render_modes": []}

    def __init__(self, env: Any):
        self.env = env
        self.observation_space = convert_space(env.observation_space)
        self.action_space = convert_space(env.action_space)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"the old gym API's reset takes no options, got {sorted(options)}")
        if seed is not None:
            self.env.seed(seed)
            self.action_space.seed(seed)
        return _cast(self.env.reset(), self.observation_space), {}

    def step(self, action: Any):
        obs, reward, done, info = self.env.step(action)
        truncated = bool(done) and bool(info.get("TimeLimit.truncated", False))
        return (
            _cast(obs, self.observation_space),
            float(reward),
            bool(done) and not truncated,
            truncated,
            info,
        )

    def close(self) -> None:
        self.env.close()


def convert_space(space: Any) -> spaces.Space:
    """An old gym (or minerl) space -> the gymnasium space of the same shape, by duck typing, since
    old gym's classes are not gymnasium's. minerl's string-valued Enum (non-VectorObf envs) has no
    equivalent."""
    if isinstance(getattr(space, "spaces", None), Mapping):
        return spaces.Dict({k: convert_space(v) for k, v in space.spaces.items()})
    if hasattr(space, "values") and hasattr(space, "n"):
        raise TypeError(
            f"{space!r}: minerl's Enum spaces are not supported; use the VectorObf envs"
        )
    if hasattr(space, "n"):
        return spaces.Discrete(int(space.n))
    if all(hasattr(space, a) for a in ("low", "high", "shape", "dtype")):
        return spaces.Box(
            np.asarray(space.low), np.asarray(space.high), tuple(space.shape), space.dtype
        )
    raise TypeError(f"cannot convert {space!r} to a gymnasium space")


def _cast(obs: Any, space: spaces.Space) -> Any:
    if isinstance(space, spaces.Dict):
        return {k: _cast(obs[k], s) for k, s in space.spaces.items()}
    return np.asarray(obs, dtype=space.dtype)


def _make_minerl(env_id: str) -> Any:
    try:
        import gym  # noqa: F401 - minerl's envs are old-gym envs
        import minerl  # noqa: F401 - importing registers the MineRL ids with gym

        # sys.modules["minerl"] is mineworld itself (the shim of docs/compatibility.md)
        if minerl.__name__ != "minerl":
            raise ImportError
    except ImportError:
        raise ModuleNotFoundError(
            f"{env_id} is a real MineRL env and needs the minerl package (with Java 8), "
            f"which is not installed; {mineworld_counterpart(env_id)}"
        ) from None
    return gym.make(env_id)


def mineworld_counterpart(env_id: str) -> str:
    """What to use instead of the MineRL id ``env_id``: its mineworld id where there is one, else
    the list."""
    twin = env_id.replace("MineRL", "mineworld/", 1)
    if twin in ENV_IDS:
        return f"use the mineworld id {twin} instead"
    return f"mineworld has no counterpart of it; its envs are {sorted(ENV_IDS)}"
