"""Smoke tests of craft_wooden.py and craft_stone.py on the tiny real dataset: train with tiny
flags, load the artifact, act in the box, refuse mismatches."""

import shutil

import numpy as np
import pytest
import torch
from conftest import assert_first_member_is_the_single_classifier, codebooks_in

import craft_stone
import craft_wooden
import seihai


@pytest.fixture(scope="module")
def workdir(tiny_codebooks, tmp_path_factory):
    """A directory with codebooks of the tiny dataset; scripts run with it as the working
    directory."""
    return codebooks_in(tmp_path_factory.mktemp("craft"), tiny_codebooks)


def _obs(batch: int) -> dict:
    rng = np.random.default_rng(0)
    return {
        "vector": rng.uniform(-1.2, 1.2, (batch, 64)).astype(np.float32),
        "pov": np.zeros((batch, 64, 64, 3), np.uint8),
    }


def _flags(tiny_dataset, out: str, *extra: str) -> list[str]:
    return [
        "--data-dir",
        str(tiny_dataset),
        "--codebooks",
        "codebooks.npz",
        "--out",
        out,
        "--run-name",
        "smoke",
        "--eval-episodes",
        "4",
        "--eval-max-steps",
        "30",
        *extra,
    ]


def test_craft_wooden_trains_loads_and_acts(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    metrics = craft_wooden.train(
        craft_wooden.parse_args(_flags(tiny_dataset, "cw.pt", "--epochs", "5"))
    )
    assert 0 <= metrics["train_accuracy"] <= 1 and 0 <= metrics["eval"]["success_rate"] <= 1
    assert (workdir / "runs" / "smoke" / "craft_wooden.json").exists()
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = craft_wooden.load_policy(
        "cw.pt", "cpu", expect={"codebook_fingerprint": codebooks.fingerprint}
    )
    actions = policy.act(_obs(5))
    assert actions.shape == (5, 64) and np.abs(actions).max() <= 1.05
    assert any(np.allclose(actions[0], c) for c in codebooks.craft_wooden_actions)
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        craft_wooden.load_policy("cw.pt", expect={"codebook_fingerprint": "other"})
    with pytest.raises(seihai.ArtifactMismatchError, match="script"):
        craft_stone.load_policy("cw.pt")


def test_craft_wooden_same_seed_same_result(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    runs = [
        craft_wooden.train(
            craft_wooden.parse_args(
                _flags(tiny_dataset, f"cw{i}.pt", "--epochs", "3", "--eval-episodes", "0")
            )
        )
        for i in range(2)
    ]
    assert runs[0]["train_accuracy"] == runs[1]["train_accuracy"]
    weights = [craft_wooden.load_policy(f"cw{i}.pt").model.state_dict() for i in range(2)]
    assert all(np.array_equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_craft_wooden_clones_the_stone_phase_over_its_actions(workdir, tiny_dataset, monkeypatch):
    """--phase CraftStonePickaxe: trained on that phase's critical steps, it acts only through the
    CraftStonePickaxe action set and is checked from that phase's start (11 cobblestones' worth)."""
    monkeypatch.chdir(workdir)
    args = craft_wooden.parse_args(
        _flags(tiny_dataset, "csbc.pt", "--epochs", "5", "--phase", "CraftStonePickaxe")
    )
    metrics = craft_wooden.train(args)
    codebooks = seihai.load_codebooks("codebooks.npz")
    assert metrics["n_actions"] == len(codebooks.craft_stone_actions)
    assert metrics["eval"]["start_inventory"]["cobblestone"] == codebooks.stone_threshold
    actions = craft_wooden.load_policy("csbc.pt").act(_obs(6))
    assert all(any(np.allclose(a, c) for c in codebooks.craft_stone_actions) for a in actions)
    assert craft_wooden.parse_args(["--phase", "CraftStonePickaxe"]).out == (
        "artifacts/craft_stone_bc.pt"
    )
    assert craft_wooden.parse_args([]).out == "artifacts/craft_wooden.pt"


def test_craft_stone_trains_loads_and_acts(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    metrics = craft_stone.train(craft_stone.parse_args(_flags(tiny_dataset, "cs.pt")))
    assert 0 <= metrics["eval"]["success_rate"] <= 1
    assert (
        metrics["eval"]["start_inventory"]["cobblestone"]
        == seihai.load_codebooks("codebooks.npz").stone_threshold
    )
    actions = craft_stone.load_policy("cs.pt").act(_obs(7))
    assert actions.shape == (7, 64) and np.abs(actions).max() <= 1.05


def test_codebooks_of_other_data_are_refused(workdir, tiny_dataset, tmp_path, monkeypatch):
    other = tmp_path / "other"
    shutil.copytree(tiny_dataset, other)
    for env in (seihai.OBTAIN_DIAMOND, seihai.OBTAIN_DIAMOND_DENSE):
        shutil.rmtree(sorted((other / env).glob("v3_*"))[-1])
    monkeypatch.chdir(workdir)
    with pytest.raises(seihai.ArtifactMismatchError, match="data_fingerprint"):
        craft_stone.train(craft_stone.parse_args(_flags(other, "refused.pt")))
    assert not (workdir / "refused.pt").exists()


def test_craft_wooden_greedy_retries_down_its_ranking_while_nothing_changes():
    """--greedy with --retry: the most likely action, then the next one each step the observation
    vector stays the same, back to the top once it changes or a new episode starts."""
    model = craft_wooden.CraftClassifier(3, hidden=8)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.zero_()
        model.net[-1].bias.copy_(torch.tensor([1.0, 3.0, 2.0]))  # ranking 1, 2, 0
    centroids = np.repeat(np.arange(3, dtype=np.float32)[:, None], 64, axis=1)
    policy = craft_wooden.CraftWoodenPolicy(model, centroids, True, True, seed=0, device="cpu")
    still, rows = {"vector": np.zeros((1, 64), np.float32)}, np.arange(1)
    acted = [policy.act(still, np.array([t == 0]), rows)[0, 0] for t in range(4)]
    assert acted == [1, 2, 0, 1]
    assert policy.act({"vector": np.ones((1, 64), np.float32)}, np.zeros(1, bool), rows)[0, 0] == 1
    repeat = craft_wooden.CraftWoodenPolicy(model, centroids, True, False, seed=0, device="cpu")
    assert [repeat.act(still, np.array([t == 0]), rows)[0, 0] for t in range(3)] == [1, 1, 1]


def test_craft_wooden_ensemble_acts_on_its_members_mean(workdir, tiny_dataset, monkeypatch):
    """--ensemble K: K classifiers, the first the --ensemble 1 one of the same seed; the greedy
    agent takes the most likely action of their mean softmax."""
    monkeypatch.chdir(workdir)
    for out, k in (("one.pt", "1"), ("four.pt", "4")):
        craft_wooden.train(
            craft_wooden.parse_args(
                _flags(tiny_dataset, out, "--epochs", "3", "--eval-episodes", "0")
                + ["--greedy", "--no-retry", "--ensemble", k]
            )
        )
    one, four = craft_wooden.load_policy("one.pt"), craft_wooden.load_policy("four.pt")
    assert_first_member_is_the_single_classifier(one.model, four.model, 4)
    members = four.model.members
    obs = _obs(64)
    vectors = torch.as_tensor(obs["vector"])
    with torch.no_grad():
        each = np.stack([torch.softmax(m(vectors), 1).numpy() for m in members])
        np.testing.assert_allclose(four.model(vectors).exp().numpy(), each.mean(axis=0), atol=1e-6)
    np.testing.assert_array_equal(four.act(obs), four.centroids[each.mean(axis=0).argmax(axis=1)])
