"""Smoke tests of discretize.py on the tiny real dataset."""

import json

import numpy as np
import pytest

import discretize
import seihai

TINY_FLAGS = ["--kmeans-n-init", "1", "--dp-n-init", "1", "--max-kmeans-samples", "2000"]


@pytest.fixture(scope="module")
def codebook_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("discretize")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(out)
        args = discretize.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--out",
                str(out / "codebooks.npz"),
                "--run-name",
                "smoke",
                *TINY_FLAGS,
            ]
        )
        codebooks = discretize.train(args)
    return out, codebooks


def test_codebooks_shapes_and_provenance(codebook_run, tiny_dataset):
    out, codebooks = codebook_run
    loaded = seihai.load_codebooks(
        out / "codebooks.npz",
        expect={"obf_key": 0, "data_fingerprint": seihai.demos_fingerprint(tiny_dataset)},
    )
    assert loaded.discrete_actions.shape == (60, 64) and loaded.meta["n_moving"] == 30
    for key in ("craft_wooden_actions", "craft_stone_actions"):
        centroids = getattr(loaded, key)
        assert 1 <= len(centroids) <= 20 and centroids.shape[1] == 64
        assert np.abs(centroids).max() <= 1.05
    assert loaded.fingerprint == codebooks.fingerprint
    assert loaded.log_threshold >= 3 and loaded.stone_threshold >= 11  # the recipes' true minimums
    metrics = json.loads((out / "runs" / "smoke" / "discretize.json").read_text())
    assert (
        metrics["sizes"]["discrete_actions"] == 60
        and metrics["log_threshold"] == loaded.log_threshold
    )


def test_same_seed_same_codebooks(codebook_run, tiny_dataset, tmp_path, monkeypatch):
    _, codebooks = codebook_run
    monkeypatch.chdir(tmp_path)
    again = discretize.train(
        discretize.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--out",
                str(tmp_path / "cb.npz"),
                "--run-name",
                "again",
                *TINY_FLAGS,
            ]
        )
    )
    assert again.fingerprint == codebooks.fingerprint


def test_decode_diagnostic_names_crafting_actions(codebook_run, capsys):
    discretize.decode_diagnostic(codebook_run[1])
    printed = capsys.readouterr().out
    assert "'craft': 'planks'" in printed and "'nearbyCraft': 'wooden_pickaxe'" in printed
