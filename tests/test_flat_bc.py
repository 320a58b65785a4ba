"""Smoke test of flat_bc.py on the tiny real dataset: train with tiny flags, load, act, refuse a mismatch."""
import numpy as np
import pytest

import flat_bc
import seihai
from conftest import codebooks_in


def test_flat_bc_trains_loads_and_acts(tiny_dataset, tiny_codebooks, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    codebooks_in(tmp_path, tiny_codebooks)
    metrics = flat_bc.train(flat_bc.parse_args(["--data-dir", str(tiny_dataset), "--codebooks", "codebooks.npz",
                                                "--out", "bc.pt", "--run-name", "smoke", "--epochs", "1",
                                                "--channels", "8", "16", "16", "--hidden", "32",
                                                "--eval-episodes", "2", "--eval-max-steps", "20"]))
    assert 0 <= metrics["validation_accuracy"] <= 1 and metrics["updates"] > 0
    assert metrics["eval"]["mean_logs"] >= 0 and (tmp_path / "runs" / "smoke" / "flat_bc.json").exists()
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = flat_bc.load_policy("bc.pt", expect={"codebook_fingerprint": codebooks.fingerprint})
    obs = {"pov": np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8),
           "vector": np.zeros((3, 64), np.float32)}
    actions = policy.act(obs, np.ones(3, dtype=bool))
    assert actions.shape == (3, 64)
    assert all(any(np.allclose(a, c) for c in codebooks.discrete_actions) for a in actions)
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        flat_bc.load_policy("bc.pt", expect={"codebook_fingerprint": "other"})
