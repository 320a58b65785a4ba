"""random_search.py: the rising exploration threshold, the mixing at its two ends, and a smoke run
on a tiny DigStone checkpoint (save, load, act in the box, refuse a changed DigStone or another
codebook)."""

import numpy as np
import pytest
from conftest import codebooks_in

import digstone
import random_search
import seihai


@pytest.fixture(scope="module")
def workdir(tiny_dataset, tiny_codebooks, tmp_path_factory):
    """Codebooks of the tiny dataset and a tiny DigStone checkpoint ds.pt."""
    out = codebooks_in(tmp_path_factory.mktemp("random_search"), tiny_codebooks)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(out)
        digstone.train(
            digstone.parse_args(
                [
                    "--data-dir",
                    str(tiny_dataset),
                    "--codebooks",
                    "codebooks.npz",
                    "--out",
                    "ds.pt",
                    "--epochs",
                    "1",
                    "--channels",
                    "4",
                    "8",
                    "8",
                    "--hidden",
                    "16",
                    "--threads",
                    "1",
                    "--eval-episodes",
                    "0",
                ]
            )
        )
    return out


def _obs(batch: int) -> dict:
    return {
        "pov": np.random.default_rng(1).integers(0, 256, (batch, 64, 64, 3), dtype=np.uint8),
        "vector": np.zeros((batch, 64), np.float32),
    }


def test_exploration_threshold_rises_linearly_to_one():
    assert np.allclose(
        random_search.exploration_threshold(np.array([0, 50, 100, 500]), 0.2, 100),
        [0.2, 0.6, 1.0, 1.0],
    )


def test_mixing_at_the_two_ends(workdir, monkeypatch):
    monkeypatch.chdir(workdir)
    dig = digstone.load_policy("ds.pt")
    every = np.ones(60, dtype=bool)
    greedy = dig.act(_obs(64))
    never = random_search.RandomSearchPolicy(
        digstone.load_policy("ds.pt"), every, 0.0, 10**9, seed=0
    )
    assert np.array_equal(never.act(_obs(64)), greedy)
    always = random_search.RandomSearchPolicy(digstone.load_policy("ds.pt"), every, 1.0, 1, seed=0)
    random_actions = always.act(_obs(64))
    assert not np.array_equal(random_actions, greedy)
    # uniform over 60 actions, not one repeated
    assert len({a.tobytes() for a in random_actions}) > 10
    rising = random_search.RandomSearchPolicy(digstone.load_policy("ds.pt"), every, 0.0, 4, seed=0)
    for _ in range(5):
        rising.act(_obs(8))
    assert rising.memory["step"].tolist() == [5] * 8
    rising.act(_obs(8), reset_mask=np.array([True] + [False] * 7))
    assert rising.memory["step"].tolist() == [1] + [6] * 7


def test_both_halves_act_within_the_phase_action_set(workdir, monkeypatch):
    monkeypatch.chdir(workdir)
    dig = digstone.load_policy("ds.pt")
    codebook = dig.codebook
    phase = np.zeros(60, dtype=bool)
    phase[np.flatnonzero(dig.allowed)[:2]] = True  # two of DigStone's actions ...
    phase[np.flatnonzero(~dig.allowed)[:3]] = True  # ... and three it never takes
    index = lambda actions: {  # noqa: E731
        int(np.flatnonzero((codebook == a).all(1))[0]) for a in actions
    }
    random_half = random_search.RandomSearchPolicy(dig, phase, 1.0, 1, seed=0)
    assert index(random_half.act(_obs(256))) == set(np.flatnonzero(phase).tolist())
    dig_half = random_search.RandomSearchPolicy(dig, phase, 0.0, 10**9, seed=0)
    assert index(dig_half.act(_obs(256))) <= set(np.flatnonzero(phase & dig.allowed).tolist())


def test_random_search_saves_loads_acts_and_refuses_mismatch(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    metrics = random_search.train(
        random_search.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--digstone",
                "ds.pt",
                "--out",
                "rs.pt",
                "--run-name",
                "smoke",
                "--eval-episodes",
                "2",
                "--eval-max-steps",
                "10",
            ]
        )
    )
    assert metrics["env_frames"] == 0 and set(metrics["eval"]) == {
        "random_search",
        "digstone_only",
        "random_actions",
    }
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = random_search.load_policy(
        "rs.pt", expect={"codebook_fingerprint": codebooks.fingerprint}
    )
    actions = policy.act(_obs(4))
    assert actions.shape == (4, 64) and np.abs(actions).max() <= 1.05
    assert all(any(np.array_equal(a, c) for c in codebooks.discrete_actions) for a in actions)
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        random_search.load_policy("rs.pt", expect={"codebook_fingerprint": "other"})
    digstone.train(
        digstone.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                "ds.pt",
                "--epochs",
                "1",
                "--channels",
                "4",
                "8",
                "8",
                "--hidden",
                "16",
                "--seed",
                "2",
                "--threads",
                "1",
                "--eval-episodes",
                "0",
            ]
        )
    )
    with pytest.raises(seihai.ArtifactMismatchError, match="hash changed"):
        random_search.load_policy("rs.pt")
