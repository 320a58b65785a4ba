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
    # the paper's five phases and two past it
    assert confusion.shape == (7, 7) and confusion.sum() > 0
    assert 0 <= metrics["validation"]["accuracy"] <= 1
    assert set(seihai.PHASES) <= set(metrics["eval"])
    assert (tmp_path / "runs" / "smoke" / "scheduler.json").exists()
    fingerprint = seihai.load_codebooks("codebooks.npz").fingerprint
    loaded = scheduler.load_policy(
        "scheduler.pt", "cpu", expect={"codebook_fingerprint": fingerprint}
    )
    phases = loaded.predict({"vector": np.zeros((6, 64), np.float32)})
    assert phases.shape == (6,) and ((0 <= phases) & (phases < len(seihai.PHASES))).all()
    with pytest.raises(seihai.ArtifactMismatchError):
        scheduler.load_policy("scheduler.pt", expect={"obf_key": 99})
    learned = seihai.load_codebooks("codebooks.npz").iron_threshold
    # the codebooks' by default
    assert scheduler.load_policy("scheduler.pt", expect={"iron_threshold": learned})
    # The paper's division (at the first iron ore) is another artifact, refused where the learned
    # one is expected.
    scheduler.train(
        scheduler.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                "paper.pt",
                "--epochs",
                "1",
            ]
            + ["--eval-episodes", "0", "--iron-threshold", "1"]
        )
    )
    if learned != 1:
        with pytest.raises(seihai.ArtifactMismatchError):
            scheduler.load_policy("paper.pt", expect={"iron_threshold": learned})
