"""mineworld.wrappers.BoxAction: the VectorObf action as a Box, for Stable-Baselines3; and the
SB3 example, where SB3 is installed (requirements-sb3.txt)."""

from __future__ import annotations

import importlib.util
import runpy
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from mineworld import minerl_compat
from mineworld.minerl_compat import make_env
from mineworld.wrappers import BoxAction
from tests.test_minerl_compat import MINERL_ID, OldGymVectorObf

HAS_SB3 = importlib.util.find_spec("stable_baselines3") is not None
ROOT = Path(__file__).resolve().parent.parent


def test_box_action_sends_the_vector_and_refuses_what_is_not_one():
    env = BoxAction(make_env("mineworld/TreechopVectorObf-v0", max_episode_steps=5))
    assert env.action_space == gymnasium.spaces.Box(-1.05, 1.05, (64,), np.float32)
    plain = make_env("mineworld/TreechopVectorObf-v0", max_episode_steps=5)
    action = np.linspace(-1, 1, 64)  # float64: cast to the Box's float32
    for e in (env, plain):
        e.reset(seed=3)
    for _ in range(3):
        ours, theirs = env.step(action), plain.step({"vector": action.astype(np.float32)})
        np.testing.assert_array_equal(ours[0]["pov"], theirs[0]["pov"])
        assert ours[1:4] == theirs[1:4]
    with pytest.raises(ValueError, match=r"shape \(64,\), got shape \(2, 64\)"):
        env.step(np.zeros((2, 64)))
    with pytest.raises(ValueError, match="ObtainDiamond-v0: BoxAction needs a VectorObf env"):
        BoxAction(make_env("mineworld/ObtainDiamond-v0"))


def test_box_action_serves_minerls_vectorobf_envs(monkeypatch):
    monkeypatch.setattr(minerl_compat, "_make_minerl", lambda env_id: OldGymVectorObf(limit=2))
    env = BoxAction(make_env(MINERL_ID))
    assert env.action_space.shape == (64,)
    env.reset(seed=1)
    assert env.step(np.full(64, 1.04, np.float32))[1:4] == (1.0, True, False)


@pytest.mark.skipif(not HAS_SB3, reason="needs requirements-sb3.txt")
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized")  # MineRL's own box, +-1.05
def test_stable_baselines3_checks_and_trains_ppo_through_box_action(tmp_path, monkeypatch, capsys):
    from stable_baselines3.common.env_checker import check_env

    check_env(BoxAction(make_env("mineworld/TreechopVectorObf-v0", max_episode_steps=10)))
    # the documented example, at a small size, from another directory: run as `python` runs it,
    # in this process so that torch and SB3 are imported once
    flags = ["--total-timesteps", "64", "--n-envs", "2", "--n-steps", "32"]
    flags += ["--max-episode-steps", "16", "--eval-episodes", "2"]
    example = ROOT / "examples" / "sb3_ppo_treechop.py"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(example), *flags])
    runpy.run_path(str(example), run_name="__main__")
    out = capsys.readouterr().out
    assert "PPO on mineworld/TreechopVectorObf-v0: 64 steps" in out
    assert "2 episodes of the trained policy" in out
    (progress,) = (tmp_path / "runs").glob("sb3_ppo_treechop__1__*/progress.csv")
    assert "time/total_timesteps" in progress.read_text()
