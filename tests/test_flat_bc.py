"""flat_bc.py on the tiny real dataset: the flat action set holds the crafting actions, the network
sees the pov and the vector, training stops early on the validation loss, and both variants
(feed-forward, GRU) load and act on row subsets of a batch with per-env state."""

import numpy as np
import pytest
import torch
from conftest import codebooks_in

import flat_bc
import seihai

TINY = [
    "--channels",
    "8",
    "16",
    "16",
    "--hidden",
    "32",
    "--vector-hidden",
    "8",
    "--batch-size",
    "64",
    "--eval-episodes",
    "2",
    "--eval-max-steps",
    "20",
]


def _obs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "pov": rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
        "vector": rng.uniform(-1, 1, (n, 64)).astype(np.float32),
    }


@pytest.mark.parametrize("memory", ["none", "gru"])
def test_flat_bc_trains_stops_early_loads_and_acts(
    memory, tiny_dataset, tiny_codebooks, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    codebooks_in(tmp_path, tiny_codebooks)
    metrics = flat_bc.train(
        flat_bc.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                "bc.pt",
                "--run-name",
                "smoke",
                "--memory",
                memory,
                "--seq-len",
                "16",
                "--streams",
                "4",
                "--frame-stack",
                "2",
                "--max-epochs",
                "3",
                "--patience",
                "1",
                *TINY,
            ]
        )
    )
    history = metrics["history"]
    assert 1 <= len(history) <= 3 and metrics["updates"] > 0
    best = min(range(len(history)), key=lambda e: history[e]["validation_loss"])
    assert (
        metrics["best_epoch"] == best
        and metrics["validation_loss"] == history[best]["validation_loss"]
    )
    # stopped only after `patience` epochs without gain
    assert len(history) == 3 or len(history) - 1 - best >= 1
    assert (
        metrics["eval"]["episodes"] == 2 and (tmp_path / "runs" / "smoke" / "flat_bc.json").exists()
    )
    codebooks = seihai.load_codebooks("codebooks.npz")
    assert metrics["n_actions"] == len(codebooks.flat_actions) > len(codebooks.discrete_actions)
    policy = flat_bc.load_policy("bc.pt", expect={"codebook_fingerprint": codebooks.fingerprint})
    actions = policy.act(_obs(3), np.ones(3, dtype=bool))
    assert actions.shape == (3, 64)
    assert all(any(np.allclose(a, c) for c in codebooks.flat_actions) for a in actions)
    # A subset of the batch acts with its own envs' state; the others' state is untouched.
    policy.act(_obs(2, seed=1), np.zeros(2, dtype=bool), env_ids=np.array([0, 2]))
    assert policy.memory["prev_action"].shape[0] == 3
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        flat_bc.load_policy("bc.pt", expect={"codebook_fingerprint": "other"})


def test_demo_steps_previous_action_is_the_last_label_and_a_start_token_at_each_demo(
    tiny_dataset, tiny_codebooks
):
    import mineworld.data

    actions = seihai.load_codebooks(tiny_codebooks).flat_actions
    data = seihai.DemoSteps(
        mineworld.data.make(seihai.OBTAIN_DIAMOND, data_dir=str(tiny_dataset)), actions
    )
    start = len(actions)
    assert (data.prev_labels[data.starts] == start).all() and len(data.starts) == 3
    inside = np.setdiff1d(np.arange(len(data.labels)), data.starts)
    assert (data.prev_labels[inside] == data.labels[inside - 1]).all()


def test_the_previous_action_is_an_input_kept_per_env_and_reset_by_the_mask():
    torch.manual_seed(0)
    model = flat_bc.PolicyNetwork(1, 5, [8, 16, 16], 16, 8, "none", prev_action_dim=4)
    obs = _obs(3)
    frames = torch.as_tensor(seihai.grey(obs["pov"]))[:, None, None]
    vectors = torch.as_tensor(obs["vector"])[:, None]
    with torch.no_grad():  # the same frame after different actions gets different logits
        after_0 = model(frames, vectors, torch.zeros(3, 1, dtype=torch.int64))[0]
        after_start = model(frames, vectors, torch.full((3, 1), 5))[0]
    assert not torch.allclose(after_0, after_start)
    policy = flat_bc.FlatBCPolicy(
        model, np.eye(5, 64, dtype=np.float32), 1, 1.0, seed=0, device="cpu"
    )
    chosen = policy.act(obs, np.ones(3, dtype=bool))
    # np.eye: the action's index
    assert policy.memory["prev_action"].tolist() == chosen.argmax(axis=1).tolist()
    before = policy.memory["prev_action"].copy()
    policy.act(seihai.take_rows(obs, np.array([2])), np.array([True]), env_ids=np.array([2]))
    assert policy.memory["prev_action"][:2].tolist() == before[:2].tolist()
    fresh = flat_bc.FlatBCPolicy(
        model, np.eye(5, 64, dtype=np.float32), 1, 0.0, seed=0, device="cpu"
    )
    fresh.act(obs, np.ones(3, dtype=bool))
    fresh.memory["prev_action"][:] = 0
    # greedy: the reset row acts from the start token, the others
    fresh.act(obs, np.array([False, True, False]))
    with torch.no_grad():  # from action 0
        greedy = [
            model(frames, vectors, torch.full((3, 1), prev))[0][:, 0].argmax(1) for prev in (0, 5)
        ]
    assert fresh.memory["prev_action"].tolist() == [
        int(greedy[0][0]),
        int(greedy[1][1]),
        int(greedy[0][2]),
    ]


def test_gru_state_is_kept_per_env_and_reset_by_the_mask():
    model = flat_bc.PolicyNetwork(1, 5, [8, 16, 16], 16, 8, "gru")
    policy = flat_bc.FlatBCPolicy(
        model, np.eye(5, 64, dtype=np.float32), 1, 1.0, seed=0, device="cpu"
    )
    obs = _obs(4)
    policy.act(obs, np.ones(4, dtype=bool))
    state = policy.memory["state"].copy()
    assert state.shape == (4, 16) and np.abs(state).sum() > 0
    policy.act(seihai.take_rows(obs, np.array([1])), np.array([False]), env_ids=np.array([1]))
    assert np.array_equal(policy.memory["state"][[0, 2, 3]], state[[0, 2, 3]])
    assert not np.array_equal(policy.memory["state"][1], state[1])
    policy.act(seihai.take_rows(obs, np.array([3])), np.array([True]), env_ids=np.array([3]))
    fresh = flat_bc.FlatBCPolicy(
        model, np.eye(5, 64, dtype=np.float32), 1, 1.0, seed=0, device="cpu"
    )
    fresh.act(seihai.take_rows(obs, np.array([3])), np.array([True]))
    # a reset row starts from the zero state
    assert np.allclose(policy.memory["state"][3], fresh.memory["state"][0])


def test_frame_stacks_never_cross_a_demo_boundary():
    data = seihai.DemoSteps.__new__(seihai.DemoSteps)
    data.frames = np.arange(5, dtype=np.uint8)[:, None, None] * np.ones((1, 64, 64), np.uint8)
    data.lengths, data.starts, data.demo = (
        np.array([2, 3]),
        np.array([0, 2]),
        np.array([0, 0, 1, 1, 1]),
    )
    stacks = data.stacks(np.array([0, 2, 4]), 3)[..., 0, 0]
    assert stacks.tolist() == [[0, 0, 0], [2, 2, 2], [2, 3, 4]]
    # one stream: the demos end to end, whole windows each
    index, first = data.streams(np.array([0, 1]), 1, 2)
    assert index.tolist() == [[[0, 1], [2, 3], [4, -1]]] and first.tolist() == [[True, True, False]]
    index, first = data.streams(np.array([1, 0]), 2, 2)  # two streams, padded with empty windows
    assert index.tolist() == [[[2, 3], [4, -1]], [[0, 1], [-1, -1]]] and first.tolist() == [
        [True, False],
        [True, False],
    ]
