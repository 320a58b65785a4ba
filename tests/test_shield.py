"""The shield (shield.py) and the rollouts it learns from (hierarchy.play.record_endings)."""

import numpy as np
import pytest
import torch

import hierarchy.play
import mineworld
import seihai
import shield
from hierarchy.play import record_endings
from hierarchy.policy import Hierarchy
from tests.conftest import codebooks_in


class _FixedCritic(torch.nn.Module):
    """Logits ``table[row's first pixel]``: the frame says which actions end the episode."""

    def __init__(self, table: np.ndarray):
        super().__init__()
        self.table = torch.as_tensor(table, dtype=torch.float32)

    def forward(self, frames):
        return self.table[frames[:, 0, 0, 0].long()]


def _obs(first_pixels: list[int]) -> dict[str, np.ndarray]:
    pov = np.zeros((len(first_pixels), 64, 64, 3), np.uint8)
    pov[:, 0, 0] = np.array(first_pixels)[:, None]  # grey of (v, v, v) is v
    return {"pov": pov, "vector": np.zeros((len(first_pixels), 64), np.float32)}


def test_the_shield_replaces_an_unsafe_action_by_the_nearest_safe_one():
    codebook = np.array([[0.0] * 64, [1.0] * 64, [1.1] * 64, [5.0] * 64], np.float32)
    table = np.full((256, 4), -9.0)
    table[1, 1] = 9.0  # frame 1: action 1 ends the episode
    table[2, 1:3] = 9.0  # frame 2: actions 1 and 2 do
    table[3] = 9.0  # frame 3: every action does
    guard = shield.Shield(_FixedCritic(table), codebook, threshold=0.5, device="cpu")
    # an agent's action need not be a codebook row: it is judged as its nearest one
    proposed = np.stack([codebook[1] + 0.01, codebook[1], codebook[1], codebook[1], codebook[3]])
    out = guard(_obs([0, 1, 2, 3, 1]), proposed.copy())
    assert np.array_equal(out[0], proposed[0])  # frame 0: nothing is unsafe
    assert np.array_equal(out[1], codebook[2])  # the nearest safe one
    assert np.array_equal(out[2], codebook[0])  # 1 and 2 unsafe: the next nearest
    assert np.array_equal(out[3], codebook[1])  # nothing safe: left as it is
    assert np.array_equal(out[4], codebook[3])  # a safe action in a frame where another is not
    assert guard.replaced == 2


class _DeathAtSeven:
    """Two envs whose pov's first pixel is the step count: env 0 dies (ends unpaid) at step 7, env
    1 is paid at its step 4 and runs to the limit."""

    num_envs = 2

    def _obs(self):
        return _obs([self.t, self.t])

    def reset(self, seed=None):
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        reward = np.array([0.0, 1.0 if self.t == 4 else 0.0], np.float32)
        return self._obs(), reward, np.array([self.t == 7, False]), np.zeros(2, bool), {}

    def close(self):
        pass


class _ActionOne:
    def act(self, obs, reset_mask=None, env_ids=None):
        return np.ones((len(obs["pov"]), 64), np.float32)


def test_record_endings_keeps_each_early_ends_last_steps_in_order(tmp_path, monkeypatch):
    monkeypatch.setattr(mineworld, "make_data_vec_env", lambda *a, **k: _DeathAtSeven())
    monkeypatch.setattr(hierarchy.play, "OTHER_STEP_SHARE", 0.0)
    codebook = np.stack([np.zeros(64), np.ones(64)]).astype(np.float32)
    meta = record_endings(
        _ActionOne(), codebook, "env", {}, 2, 20, 0, tmp_path / "endings.npz", {"method": "x"}
    )
    rows, written = shield.load_rollouts(tmp_path / "endings.npz")
    assert written == meta and meta["method"] == "x"
    assert meta["episodes"] == 2 and meta["env_frames"] == 7 + 20
    # env 0's seven steps, the pov it acted on at each, its last (step 7's) action the fatal one
    assert rows["episode"].tolist() == [0] * 7
    assert rows["frames"][:, 0, 0].tolist() == list(range(7))
    assert rows["ended"].tolist() == [False] * 6 + [True] and set(rows["action"]) == {1}
    assert meta["fingerprint"] == seihai.hash_arrays(rows)
    assert not list(tmp_path.glob(".*"))  # written through a temp file, then renamed


def test_a_rollouts_file_that_is_not_one_is_refused_by_name(tmp_path):
    path = tmp_path / "endings.npz"
    np.savez(path, frames=np.zeros((1, 64, 64), np.uint8))
    with pytest.raises(seihai.CorruptArtifactError, match="endings.npz"):
        shield.load_rollouts(path)


def test_the_shield_learns_which_action_ends_an_episode(tiny_codebooks, tmp_path, monkeypatch):
    """Synthetic rollouts: action 1 ends the episode where the frame has a bright square, and
    nothing else ever does; the fitted shield stops it there and leaves the rest."""
    monkeypatch.chdir(codebooks_in(tmp_path, tiny_codebooks))
    codebooks = seihai.load_codebooks("codebooks.npz")
    rng = np.random.default_rng(0)
    n = 1200
    frames = rng.integers(0, 60, size=(n, 64, 64), dtype=np.uint8)
    danger = rng.random(n) < 0.5
    frames[danger, 24:40, 24:40] = 250
    action = rng.integers(0, 4, size=n)
    rows = {
        "frames": frames,
        "action": action,
        "ended": danger & (action == 1),
        "episode": np.arange(n) % 40,
    }
    shield.save_rollouts(
        "endings.npz",
        rows,
        {"episodes": 40, "env_frames": n, "codebook_fingerprint": codebooks.fingerprint},
    )
    args = shield.parse_args(
        ["--rollouts", "endings.npz", "--codebooks", "codebooks.npz", "--out", "shield.pt"]
        + ["--epochs", "4", "--batch-size", "32", "--learning-rate", "1e-3"]
        + ["--channels", "8", "8", "8", "--hidden", "32", "--threads", "1"]
    )
    metrics = shield.train(args)
    assert metrics["env_frames"] == n
    last = metrics["history"][-1]
    assert last["stopped"] >= 0.9 and last["replaced_needlessly"] <= 0.1
    guard = shield.load_policy("shield.pt", expect={"codebook_fingerprint": codebooks.fingerprint})
    safe_one = codebooks.discrete_actions[1][None]
    grey = rng.integers(0, 60, size=(2, 64, 64), dtype=np.uint8)
    grey[1, 24:40, 24:40] = 250  # the second frame has the square
    pov = np.repeat(grey[..., None], 3, axis=-1)
    out = guard({"pov": pov}, np.repeat(safe_one, 2, axis=0))
    assert np.array_equal(out[0], safe_one[0]) and not np.array_equal(out[1], safe_one[0])


def test_a_shield_refuses_rollouts_of_other_codebooks(tiny_codebooks, tmp_path, monkeypatch):
    monkeypatch.chdir(codebooks_in(tmp_path, tiny_codebooks))
    rows = {
        "frames": np.zeros((2, 64, 64), np.uint8),
        "action": np.zeros(2, np.int64),
        "ended": np.array([False, True]),
        "episode": np.array([0, 1]),
    }
    shield.save_rollouts(
        "endings.npz", rows, {"episodes": 2, "env_frames": 2, "codebook_fingerprint": "other"}
    )
    args = shield.parse_args(["--rollouts", "endings.npz", "--codebooks", "codebooks.npz"])
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        shield.train(args)


class _Always:
    def predict(self, obs):
        return np.zeros(len(obs["vector"]), np.int64)


class _Marker:
    def act(self, obs, reset_mask=None, env_ids=None):
        return np.full((len(obs["vector"]), 64), 7.0, np.float32)


def test_the_hierarchy_plays_every_agents_action_through_its_shield():
    seen = []

    def halve_the_first(obs, action):
        seen.append(action.copy())
        action[0] /= 2
        return action

    hierarchy = Hierarchy(_Always(), [_Marker()], shield=halve_the_first)
    out = hierarchy.act(_obs([0, 0]), np.ones(2, bool), np.arange(2))
    assert (seen[0] == 7.0).all() and (out[0] == 3.5).all() and (out[1] == 7.0).all()
