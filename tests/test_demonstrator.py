"""The scripted demonstrator: its episodes are legal, replayable in the registered envs, and
reproducible."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import mineworld  # noqa: F401 - registers the env ids
from mineworld import items as T
from mineworld.demonstrator import REWARD_ITEMS, play_episode
from mineworld.obfuscation import Obfuscator
from mineworld.rules import WorldBatch

# world and skill seeds of an ObtainDiamond episode that reaches the diamond (checked below)
SEED = 6


@pytest.fixture(scope="module")
def diamond_run():
    """One ObtainDiamond episode, with the raw actions the world was actually stepped with."""
    applied = []
    step = WorldBatch.step

    def recording_step(self, act):
        applied.append(act)
        return step(self, act)

    WorldBatch.step = recording_step
    try:
        episode = play_episode("ObtainDiamond", SEED, SEED, obf_key=3, texture_key=5)
    finally:
        WorldBatch.step = step
    return episode, applied


def test_episode_shapes_and_meta(diamond_run):
    ep, _ = diamond_run
    n = ep.meta["steps"]
    assert ep.success and ep.meta["items"]["diamond"] == n - 1  # the diamond ends the episode
    assert ep.pov.shape == (n + 1, 64, 64, 3) and ep.pov.dtype == np.uint8
    assert ep.obs_vector.shape == (n + 1, 64) and ep.action_vector.shape == (n, 64)
    assert set(ep.rewards) == {"ObtainDiamond", "ObtainDiamondDense"}
    assert all(r.shape == (n,) and r.dtype == np.float32 for r in ep.rewards.values())
    firsts = [ep.meta["items"][name] for name in REWARD_ITEMS]
    assert all(f >= 0 for f in firsts)
    # Sparse reward pays each item's value once, at the step it was first obtained.
    expected = np.zeros(n, dtype=np.float32)
    for name, first in zip(REWARD_ITEMS, firsts):
        expected[first] += T.REWARD_VALUES[name]
    np.testing.assert_array_equal(ep.rewards["ObtainDiamond"], expected)
    # repeats pay too
    assert ep.rewards["ObtainDiamondDense"].sum() > ep.rewards["ObtainDiamond"].sum()


def test_action_vectors_decode_to_the_applied_actions(diamond_run):
    ep, applied = diamond_run
    assert len(applied) == len(ep.action_vector)
    decoded = Obfuscator(3).decode_action(ep.action_vector)
    keys = np.concatenate([a.keys for a in applied])
    camera = np.concatenate([a.camera for a in applied])
    np.testing.assert_array_equal(decoded.keys, keys)
    for name in T.ENUMS:
        np.testing.assert_array_equal(
            getattr(decoded, name), np.concatenate([getattr(a, name) for a in applied])
        )
    # float32 round trip through the mixing
    np.testing.assert_allclose(decoded.camera, camera, atol=1e-3)
    # turns are unambiguous: nowhere near the threshold
    for yaw in (camera[:, 1], decoded.camera[:, 1]):
        assert not (
            (np.abs(yaw) > T.CAMERA_TURN_DEGREES - 1) & (np.abs(yaw) < T.CAMERA_TURN_DEGREES + 1)
        ).any()
    assert (np.abs(camera[:, 1]) >= T.CAMERA_TURN_DEGREES).any() and keys[:, T.KEY["attack"]].any()
    assert (
        (decoded.craft > 0).any()
        and (decoded.nearbyCraft > 0).any()
        and (decoded.nearbySmelt > 0).any()
    )


@pytest.mark.parametrize("env_name", ["ObtainDiamond", "ObtainDiamondDense"])
def test_replay_in_the_env_reproduces_the_episode(diamond_run, env_name):
    ep, _ = diamond_run
    env = gymnasium.make(
        f"mineworld/{env_name}VectorObf-v0", obf_key=3, texture_key=5, info_state=True
    )
    obs, _ = env.reset(seed=SEED)
    np.testing.assert_array_equal(obs["pov"], ep.pov[0])
    np.testing.assert_array_equal(obs["vector"], ep.obs_vector[0])
    rewards = []
    for t, vector in enumerate(ep.action_vector):
        obs, reward, terminated, truncated, info = env.step({"vector": vector})
        np.testing.assert_array_equal(obs["pov"], ep.pov[t + 1])
        np.testing.assert_array_equal(obs["vector"], ep.obs_vector[t + 1])
        rewards.append(reward)
        assert not info["dead"]  # never onto lava
        assert (terminated or truncated) == (t == len(ep.action_vector) - 1)
    np.testing.assert_array_equal(np.array(rewards, dtype=np.float32), ep.rewards[env_name])
    env.close()


def test_same_seeds_same_episode_other_skill_other_episode():
    a = play_episode("ObtainDiamond", 5, 11)
    b = play_episode("ObtainDiamond", 5, 11)
    for name in ("pov", "obs_vector", "action_vector"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name in a.rewards:
        np.testing.assert_array_equal(a.rewards[name], b.rewards[name])
    assert a.meta == b.meta and a.success == b.success
    c = play_episode("ObtainDiamond", 5, 12)
    assert c.meta["skill"] != a.meta["skill"]
    n = min(len(a.action_vector), len(c.action_vector))
    assert not np.array_equal(a.action_vector[:n], c.action_vector[:n])
    np.testing.assert_array_equal(a.pov[0], c.pov[0])  # the same world


def test_treechop_collects_logs_and_replays():
    ep = play_episode("Treechop", 4, 4)
    assert set(ep.rewards) == {"Treechop"}
    logs = ep.rewards["Treechop"].sum()
    assert logs > 0 and ep.meta["items"]["log"] >= 0
    assert ep.success == (logs >= 64)
    env = gymnasium.make("mineworld/TreechopVectorObf-v0")
    obs, _ = env.reset(seed=4)
    rewards = []
    for vector in ep.action_vector:
        obs, reward, *_ = env.step({"vector": vector})
        rewards.append(reward)
    np.testing.assert_array_equal(obs["vector"], ep.obs_vector[-1])
    np.testing.assert_array_equal(np.array(rewards, dtype=np.float32), ep.rewards["Treechop"])


def test_some_treechop_players_finish():
    assert sum(play_episode("Treechop", s, 100 + s).success for s in range(4)) >= 2


def test_obtain_diamond_players_make_tools_and_differ():
    episodes = [play_episode("ObtainDiamond", s, 200 + s) for s in range(4)]
    assert any(ep.meta["items"]["wooden_pickaxe"] >= 0 for ep in episodes)
    assert len({ep.meta["steps"] for ep in episodes}) == len(episodes)
    for ep in episodes:  # milestones come in tech-tree order
        items = ep.meta["items"]
        for later, earlier in (
            ("planks", "log"),
            ("wooden_pickaxe", "crafting_table"),
            ("stone_pickaxe", "cobblestone"),
            ("iron_ingot", "iron_ore"),
            ("diamond", "iron_pickaxe"),
        ):
            if items[later] >= 0:
                assert 0 <= items[earlier] < items[later]


def test_rejects_unknown_task():
    with pytest.raises(ValueError):
        play_episode("Navigate", 0, 0)
