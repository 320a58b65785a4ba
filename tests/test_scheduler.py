"""Smoke test of scheduler.py on the tiny real dataset."""

import numpy as np
import pytest
from conftest import codebooks_in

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
