"""make_env / make_vec_env for both worlds, and the gymnasium adapter of minerl's old gym API,
tested against a stand-in old-gym env with MineRL's exact VectorObf spaces."""

from __future__ import annotations

import importlib.util
from collections import OrderedDict

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from mineworld import minerl_compat
from mineworld.envs import MineVectorEnv
from mineworld.minerl_compat import OldGymAdapter, convert_space, make_env, make_vec_env

MINERL_ID = "MineRLObtainDiamondVectorObf-v0"
HAS_MINERL = importlib.util.find_spec("minerl") is not None


class OldBox:
    """Old gym's Box as minerl 0.3 builds it (not a gymnasium space)."""

    def __init__(self, low, high, shape, dtype):
        self.shape, self.dtype = shape, np.dtype(dtype)
        self.low, self.high = np.full(shape, low, self.dtype), np.full(shape, high, self.dtype)


class OldDict:
    def __init__(self, spaces):
        self.spaces = OrderedDict(spaces)


class OldEnum:
    def __init__(self, *values):
        self.values, self.n = values, len(values)


class OldGymVectorObf:
    """Old gym API: ``seed(s)``, ``reset() -> obs``, ``step -> obs, reward, done, info``; ends after
    ``limit`` steps as a time-out (``TimeLimit.truncated``) unless an action's first entry is > 1 (a
    terminal state). Observations come as float64 vectors, as minerl's may. obs["vector"][0] is the
    seed, [1] the step."""

    observation_space = OldDict(
        {
            "pov": OldBox(0, 255, (64, 64, 3), np.uint8),
            "vector": OldBox(-1.2000000476837158, 1.2000000476837158, (64,), np.float32),
        }
    )
    action_space = OldDict(
        {"vector": OldBox(-1.0499999523162842, 1.0499999523162842, (64,), np.float32)}
    )

    def __init__(self, limit=3):
        self.limit, self.seeded, self.t, self.closed = limit, 0, 0, False

    def seed(self, seed):
        self.seeded = seed

    def _obs(self):
        vector = np.zeros(64)
        vector[0], vector[1] = self.seeded % 100 / 100, self.t / 100
        return OrderedDict(pov=np.full((64, 64, 3), self.t, np.uint8), vector=vector)

    def reset(self):
        self.t = 0
        return self._obs()

    def step(self, action):
        self.t += 1
        if action["vector"][0] > 1:
            return self._obs(), 1.0, True, {}
        timeout = self.t >= self.limit
        return self._obs(), 0.5, timeout, {"TimeLimit.truncated": True} if timeout else {}

    def close(self):
        self.closed = True


def test_spaces_convert_to_mineworlds_vectorobf_spaces():
    adapter = OldGymAdapter(OldGymVectorObf())
    native = gymnasium.make("mineworld/ObtainDiamondVectorObf-v0")
    for ours, theirs in (
        (adapter.observation_space, native.observation_space),
        (adapter.action_space, native.action_space),
    ):
        assert isinstance(ours, gymnasium.spaces.Dict) and ours.keys() == theirs.keys()
        for key in ours:
            assert ours[key].shape == theirs[key].shape and ours[key].dtype == theirs[key].dtype
            np.testing.assert_allclose(ours[key].low, theirs[key].low)
            np.testing.assert_allclose(ours[key].high, theirs[key].high)
    assert convert_space(OldDict({"n": type("D", (), {"n": 4})()}))[
        "n"
    ] == gymnasium.spaces.Discrete(4)
    with pytest.raises(TypeError, match="Enum"):
        convert_space(OldEnum("none", "log"))


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # MineRL's own box, +-1.05
def test_adapter_speaks_gymnasium():
    inner = OldGymVectorObf(limit=3)
    env = OldGymAdapter(inner)
    obs, info = env.reset(seed=7)
    assert (
        inner.seeded == 7
        and info == {}
        and obs["vector"].dtype == np.float32
        and obs in env.observation_space
    )
    noop = {"vector": np.zeros(64, np.float32)}
    assert env.step(noop)[1:4] == (0.5, False, False)
    env.step(noop)
    obs, reward, terminated, truncated, info = env.step(noop)
    assert (terminated, truncated) == (False, True) and info["TimeLimit.truncated"]
    env.reset()
    obs, reward, terminated, truncated, _ = env.step({"vector": np.full(64, 1.04, np.float32)})
    assert (reward, terminated, truncated) == (1.0, True, False)
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"inventory": {}})
    env.close()
    assert inner.closed
    check_env(OldGymAdapter(OldGymVectorObf()), skip_render_check=True)


def test_make_env_and_make_vec_env_build_mineworld_envs():
    env = make_env("mineworld/TreechopVectorObf-v0", obf_key=2)
    assert env.unwrapped.core.obfuscator.obf_key == 2
    vec = make_vec_env("mineworld/ObtainDiamondVectorObf-v0", 3, obf_key=2, texture_key=1)
    assert isinstance(vec, MineVectorEnv) and vec.num_envs == 3
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    first, _ = vec.reset(seed=5)
    again, _ = make_vec_env(
        "mineworld/ObtainDiamondVectorObf-v0", 3, obf_key=2, texture_key=1
    ).reset(seed=5)
    np.testing.assert_array_equal(first["vector"], again["vector"])


@pytest.mark.skipif(HAS_MINERL, reason="minerl is installed")
def test_minerl_ids_without_minerl_say_so():
    with pytest.raises(
        ModuleNotFoundError, match="needs the minerl package.*mineworld/ObtainDiamondVectorObf-v0"
    ):
        make_env(MINERL_ID)
    with pytest.raises(
        ModuleNotFoundError,
        match="mineworld has no counterpart of it; its envs are .*mineworld/TreechopVectorObf-v0",
    ):
        make_env("MineRLNavigateDense-v0")
    with pytest.raises(TypeError, match="takes no kwargs"):
        make_env(MINERL_ID, obf_key=0)


def test_minerl_ids_go_through_the_adapter(monkeypatch):
    monkeypatch.setattr(minerl_compat, "_make_minerl", lambda env_id: OldGymVectorObf(limit=2))
    assert isinstance(make_env(MINERL_ID), OldGymAdapter)
    vec = make_vec_env(MINERL_ID, 2)
    try:
        obs, _ = vec.reset(seed=10)
        # env i is seeded with seed + i
        np.testing.assert_allclose(obs["vector"][:, 0], [0.10, 0.11])
        noop = {"vector": np.zeros((2, 64), np.float32)}
        vec.step(noop)
        obs, reward, terminated, truncated, info = vec.step(noop)
        assert truncated.all() and not terminated.any()
        # same-step autoreset, as mineworld's vector env: the finished episodes' last obs in info
        assert info["_final_obs"].all()
        np.testing.assert_allclose([o["vector"][1] for o in info["final_obs"]], 0.02, rtol=1e-6)
        np.testing.assert_array_equal(obs["vector"][:, 1], 0)
    finally:
        vec.close()


def test_make_data_vec_env_matches_the_data(monkeypatch):
    mineworld_data = {
        "env_id": "mineworld/ObtainDiamondVectorObf-v0",
        "obf_key": 3,
        "texture_key": 1,
    }
    minerl_data = {"env_id": MINERL_ID}  # real MineRL data records no keys
    env = minerl_compat.make_data_vec_env(
        "mineworld/ObtainDiamondVectorObf-v0",
        2,
        mineworld_data,
        max_episode_steps=7,
        start_inventory={"log": 2},
    )
    assert isinstance(env, MineVectorEnv) and env.core.obfuscator.obf_key == 3
    with pytest.raises(ValueError, match="does not match the data.*use a mineworld env id"):
        minerl_compat.make_data_vec_env(MINERL_ID, 2, mineworld_data)
    with pytest.raises(ValueError, match="does not match the data.*use a MineRL env id"):
        minerl_compat.make_data_vec_env("mineworld/ObtainDiamondVectorObf-v0", 2, minerl_data)
    with pytest.raises(ValueError, match="cannot start holding items.*--eval-episodes 0"):
        minerl_compat.make_data_vec_env(
            "mineworld/ObtainDiamondVectorObf-v0", 2, minerl_data, start_inventory={"log": 2}
        )
    monkeypatch.setattr(minerl_compat, "_make_minerl", lambda env_id: OldGymVectorObf(limit=100))
    vec = minerl_compat.make_data_vec_env(MINERL_ID, 2, minerl_data, max_episode_steps=2)
    try:
        vec.reset(seed=0)
        noop = {"vector": np.zeros((2, 64), np.float32)}
        assert not vec.step(noop)[3].any()
        assert vec.step(noop)[3].all()  # our TimeLimit, long before the stand-in's own 100
    finally:
        vec.close()
