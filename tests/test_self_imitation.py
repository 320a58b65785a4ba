"""Self-imitation's data: the hierarchy's own paid episodes recorded on twin envs and written in the
demos' layout, whole or not at all."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import codebooks_in

import search_ore
import seihai
from hierarchy.components import HIERARCHIES, SELF_IMITATION
from hierarchy.pipeline import own_worlds
from hierarchy.play import dense_env_id, record_paid_episodes
from mineworld import data, demos
from mineworld.demonstrator import Episode

SPARSE, DENSE = "MineRLObtainDiamondVectorObf-v0", "MineRLObtainDiamondDenseVectorObf-v0"


class Replay:
    """A policy that takes one recorded trajectory's actions in order, then no-ops."""

    def __init__(self, actions: np.ndarray):
        self.actions, self.t = actions, 0

    def act(self, obs, reset_mask, env_ids):
        action = self.actions[self.t] if self.t < len(self.actions) else np.zeros(64)
        self.t += 1
        return np.asarray(action, dtype=np.float32)[None].repeat(len(env_ids), axis=0)


def test_a_replayed_demo_is_recorded_as_the_demo_up_to_its_last_paid_step(tiny_dataset, tmp_path):
    sparse, dense = data.make(SPARSE, tiny_dataset), data.make(DENSE, tiny_dataset)
    name = max(sparse.get_trajectory_names(), key=lambda n: sparse.load_trajectory(n).reward.sum())
    demo, demo_dense = sparse.load_trajectory(name), dense.load_trajectory(name)
    assert demo.reward.sum() > 0
    world = demo.metadata["world_seed"]
    out = tmp_path / "own"
    env_id = sparse.env_kwargs["env_id"]
    made_with = {"policy": "replay"}
    summary = record_paid_episodes(
        Replay(demo.action_vector), env_id, sparse.env_kwargs, 1, len(demo), world, out, made_with
    )
    assert summary["written"] == 1 and summary["env_frames"] == len(demo)
    paid = np.flatnonzero(demo_dense.reward > 0)
    n = int(paid[-1]) + 1
    assert summary["kept_steps"] == n
    for pipe_name, reference in ((SPARSE, demo), (DENSE, demo_dense)):
        pipe = data.make(pipe_name, out)
        [recorded_name] = pipe.get_trajectory_names()
        assert recorded_name.endswith(f"-world{world}")
        recorded = pipe.load_trajectory(recorded_name)
        np.testing.assert_array_equal(recorded.pov, reference.pov[: n + 1])
        np.testing.assert_array_equal(recorded.obs_vector, reference.obs_vector[: n + 1])
        np.testing.assert_array_equal(recorded.action_vector, reference.action_vector[:n])
        np.testing.assert_array_equal(recorded.reward, reference.reward[:n])
        assert recorded.metadata["recorded_by"] == made_with
        assert pipe.env_kwargs == (sparse if pipe_name == SPARSE else dense).env_kwargs
    # the demos' reader joins the two streams as it joins the demos'
    own = seihai.load_demos(str(out))
    assert own.names == [recorded_name] and own.env_kwargs == sparse.env_kwargs


def test_an_unpaid_episode_is_not_written(tiny_dataset, tmp_path):
    sparse = data.make(SPARSE, tiny_dataset)
    summary = record_paid_episodes(
        Replay(np.zeros((0, 64))), sparse.env_kwargs["env_id"], sparse.env_kwargs, 2, 20, 5,
        tmp_path / "own", {},
    )  # fmt: skip
    assert summary == {"episodes": 2, "written": 0, "kept_steps": 0, "env_frames": 40}
    assert data.make(SPARSE, tmp_path / "own").get_trajectory_names() == []


def test_only_sparse_mineworld_obtain_diamond_has_a_dense_twin():
    assert dense_env_id("mineworld/ObtainDiamondVectorObf-v0") == (
        "mineworld/ObtainDiamondDenseVectorObf-v0"
    )
    for env_id in ("mineworld/ObtainDiamondDenseVectorObf-v0", "MineRLObtainDiamondVectorObf-v0"):
        with pytest.raises(ValueError, match="twin"):
            dense_env_id(env_id)


def episode(n: int, seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(
        pov=rng.integers(0, 256, (n + 1, 64, 64, 3), dtype=np.uint8),
        obs_vector=rng.uniform(-1, 1, (n + 1, 64)).astype(np.float32),
        action_vector=rng.uniform(-1, 1, (n, 64)).astype(np.float32),
        rewards={r: np.ones(n, np.float32) for r in ("ObtainDiamond", "ObtainDiamondDense")},
        success=False,
    )


def test_an_interrupted_write_keeps_the_old_root_and_leaves_no_part_of_the_new(tmp_path):
    out = tmp_path / "own"
    assert demos.write_episodes(out, [("v3_a", episode(3, 0), {})], 1, 2, {"round": 1}) == 1

    def interrupted():
        yield "v3_b", episode(4, 1), {}
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        demos.write_episodes(out, interrupted(), 1, 2, {"round": 2})
    assert data.make(SPARSE, out).get_trajectory_names() == ["v3_a"]
    assert data.make(SPARSE, out).env_kwargs["obf_key"] == 1
    # the next write replaces the old root whole, and clears the interrupted one's temp
    assert demos.write_episodes(out, [("v3_c", episode(2, 2), {})], 1, 2, {"round": 3}) == 1
    assert data.make(DENSE, out).get_trajectory_names() == ["v3_c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["own"]


def test_search_ore_learns_from_own_episodes_in_its_training_set_only(
    tiny_dataset, tiny_codebooks, tmp_path, monkeypatch
):
    monkeypatch.chdir(codebooks_in(tmp_path, tiny_codebooks))
    # the demos themselves stand in for a data root of own episodes
    own = tmp_path / "own"
    for name in (SPARSE, DENSE):
        shutil.copytree(tiny_dataset / name, own / name)
    shutil.copy(tiny_dataset / "VERSION", own / "VERSION")

    def train(*extra: str) -> dict:
        flags = ["--data-dir", str(tiny_dataset), "--codebooks", "codebooks.npz"]
        flags += ["--phase", "ChopTree", "--epochs", "1", "--validation-fraction", "0.34"]
        flags += ["--before-goal", "0", "--channels", "4", "8", "8"]
        flags += ["--hidden", "16", "--threads", "1", "--eval-episodes", "0", *extra]
        return search_ore.train(search_ore.parse_args(flags))

    demos_only = train("--out", "demos.pt")
    with_own = train("--out", "own.pt", "--self-data-dir", str(own))
    assert with_own["n_validation"] == demos_only["n_validation"] > 0
    n_demo_rows = demos_only["n_train"] + demos_only["n_validation"]
    assert with_own["n_train"] == demos_only["n_train"] + n_demo_rows
    meta = seihai.load_artifact("own.pt")[1]
    assert meta["self_data_fingerprint"] == seihai.demos_fingerprint(str(own))
    assert "self_data_fingerprint" not in seihai.load_artifact("demos.pt")[1]
    # a second round's root: both rounds' steps join the training set, under one fingerprint
    shutil.copytree(own, tmp_path / "own_2")
    two_rounds = train("--out", "two.pt", "--self-data-dir", str(own), "--self-data-dir", "own_2")
    assert two_rounds["n_train"] == demos_only["n_train"] + 2 * n_demo_rows
    assert two_rounds["n_validation"] == demos_only["n_validation"]
    fingerprints = [seihai.demos_fingerprint(str(own)), seihai.demos_fingerprint("own_2")]
    assert (
        seihai.load_artifact("two.pt")[1]["self_data_fingerprint"]
        == (seihai.joined_fingerprint(fingerprints))
        != fingerprints[0]
    )
    # --self-data-finished: only the own episodes that finished the phase, here the one demo that
    # counts the log threshold's logs (the other two never do)
    finished = train("--out", "finished.pt", "--self-data-dir", str(own), "--self-data-finished")
    codebooks = seihai.load_codebooks("codebooks.npz")
    data = seihai.phased_transitions(
        seihai.load_demos(str(own)), codebooks.log_threshold, codebooks.stone_threshold
    )
    done = seihai.finished_phase(data, seihai.CHOP_TREE)
    assert 0 < done.sum() < len(done)
    chop_rows = (data.phase == seihai.CHOP_TREE) & done[data.trajectory]
    assert finished["n_train"] == demos_only["n_train"] + chop_rows.sum()
    # episodes played under another obfuscation key are refused, naming the flag
    info = json.loads((own / SPARSE / "dataset.json").read_text())
    (own / SPARSE / "dataset.json").write_text(json.dumps({**info, "obf_key": 99}))
    with pytest.raises(ValueError, match="--self-data-dir"):
        train("--out", "refused.pt", "--self-data-dir", str(own))


def test_each_round_plays_worlds_of_its_own_within_the_seeds():
    first_round, held = SELF_IMITATION, HIERARCHIES[SELF_IMITATION].imitates
    assert own_worlds(held, 200, 3_010_000) == 3_010_000  # the first round: the seed's first worlds
    assert own_worlds(first_round, 200, 3_010_000) == 3_010_200  # the second: the next 200
    with pytest.raises(ValueError, match="--own-episodes 6000: 2 rounds"):
        own_worlds(first_round, 6000, 3_010_000)


def test_a_demo_finished_a_phase_when_its_last_observation_is_past_it_or_it_got_the_diamond(
    tiny_dataset, tiny_codebooks
):
    demos = seihai.load_demos(str(tiny_dataset))
    codebooks = seihai.load_codebooks(str(tiny_codebooks))
    thresholds = (codebooks.log_threshold, codebooks.stone_threshold, codebooks.iron_threshold)
    data = seihai.phased_transitions(demos, *thresholds)
    last = np.array(
        [
            seihai.phase_labels(np.array(data.points[name]), len(rewards) + 1)[-1]
            for name, rewards in zip(data.names, demos.dense_rewards)
        ]
    )
    diamond = np.array(
        [(np.rint(r).astype(np.int64) == seihai.DIAMOND).any() for r in demos.sparse_rewards]
    )
    assert diamond.any() and not diamond.all()  # the tiny demos: one gets the diamond
    for phase in range(seihai.SEARCH_DIAMOND):
        np.testing.assert_array_equal(seihai.finished_phase(data, phase), last > phase)
    np.testing.assert_array_equal(seihai.finished_phase(data, seihai.SEARCH_DIAMOND), diamond)
