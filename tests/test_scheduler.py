"""Smoke test of scheduler.py on the tiny real dataset."""

import numpy as np
import pytest
import torch
from conftest import assert_first_member_is_the_single_classifier, codebooks_in

import scheduler
import seihai


def test_scheduler_trains_loads_and_predicts(tiny_dataset, tiny_codebooks, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    codebooks_in(tmp_path, tiny_codebooks)
    metrics = scheduler.train(
        scheduler.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                "scheduler.pt",
                "--run-name",
                "smoke",
                "--epochs",
                "2",
                "--eval-episodes",
                "2",
            ]
        )
    )
    confusion = np.array(metrics["validation"]["confusion"])
    # the paper's five phases by default
    assert confusion.shape == (5, 5) and confusion.sum() > 0
    assert 0 <= metrics["validation"]["accuracy"] <= 1
    assert set(seihai.PAPER_PHASES) <= set(metrics["eval"])
    assert (tmp_path / "runs" / "smoke" / "scheduler.json").exists()
    fingerprint = seihai.load_codebooks("codebooks.npz").fingerprint
    loaded = scheduler.load_policy(
        "scheduler.pt", "cpu", expect={"codebook_fingerprint": fingerprint}
    )
    phases = loaded.predict({"vector": np.zeros((6, 64), np.float32)})
    assert phases.shape == (6,) and ((0 <= phases) & (phases < 5)).all()
    with pytest.raises(seihai.ArtifactMismatchError):
        scheduler.load_policy("scheduler.pt", expect={"obf_key": 99})
    # Past the paper: seven phases at the learned iron threshold, or at the first iron ore (the
    # paper's division), each its own artifact, refused where another is expected.
    learned = seihai.load_codebooks("codebooks.npz").iron_threshold
    assert scheduler.load_policy("scheduler.pt", expect={"iron_threshold": None})
    for out, extra in (("seven.pt", []), ("paper.pt", ["--iron-threshold", "1"])):
        seven = scheduler.train(
            scheduler.parse_args(
                ["--data-dir", str(tiny_dataset), "--codebooks", "codebooks.npz", "--out", out]
                + ["--epochs", "1", "--eval-episodes", "1", "--phases", "7", *extra]
            )
        )
        assert np.array(seven["validation"]["confusion"]).shape == (7, 7)
        assert set(seven["eval"]) - {"mean_correct"} == set(seihai.PHASES)
        policy = scheduler.load_policy(
            out, expect={"iron_threshold": int(extra[1]) if extra else learned}
        )
        assert policy.predict({"vector": np.zeros((2, 64), np.float32)}).max() < 7
    with pytest.raises(seihai.ArtifactMismatchError):
        scheduler.load_policy("seven.pt", expect={"iron_threshold": None})


def test_iron_threshold_needs_the_seven_phases():
    with pytest.raises(SystemExit):
        scheduler.parse_args(["--iron-threshold", "1"])  # the five phases have no iron division
    assert scheduler.parse_args(["--phases", "7", "--iron-threshold", "1"]).iron_threshold == 1


def test_an_ensemble_averages_its_members_and_its_first_is_the_single_classifier(
    tiny_dataset, tiny_codebooks, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    codebooks_in(tmp_path, tiny_codebooks)
    common = ["--data-dir", str(tiny_dataset), "--codebooks", "codebooks.npz", "--phases", "7"]
    common += ["--epochs", "2", "--eval-episodes", "0", "--seed", "4"]
    for out, k in (("one.pt", "1"), ("three.pt", "3")):
        scheduler.train(scheduler.parse_args([*common, "--out", out, "--ensemble", k]))
    one, three = scheduler.load_policy("one.pt"), scheduler.load_policy("three.pt")
    assert_first_member_is_the_single_classifier(one.model, three.model, 3)
    members = three.model.members
    vectors = np.random.default_rng(0).normal(size=(32, 64)).astype(np.float32)
    with torch.no_grad():
        each = [torch.softmax(m(torch.as_tensor(vectors)), dim=1).numpy() for m in members]
    mean = np.mean(each, axis=0)
    obs = {"vector": vectors}
    np.testing.assert_allclose(three.probabilities(obs), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(three.predict(obs), mean.argmax(axis=1))
    # a scheduler saved before --ensemble existed has no such flag: it loads as one classifier
    payload, meta = seihai.load_artifact("one.pt")
    del meta["flags"]["ensemble"]
    seihai.save_artifact("old.pt", payload, meta)
    old = scheduler.load_policy("old.pt")
    np.testing.assert_array_equal(old.probabilities(obs), one.probabilities(obs))
