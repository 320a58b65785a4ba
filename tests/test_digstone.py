"""digstone.py: the LarMI loss by hand and its margin, that it can be driven to zero, and a
CleanRL-like smoke run on the tiny real dataset (train offline, load the checkpoint, act in the box,
refuse mismatches)."""

import numpy as np
import pytest
import torch
from conftest import codebooks_in

import choptree
import digstone
import seihai


@pytest.fixture(scope="module")
def workdir(tiny_codebooks, tmp_path_factory):
    """A directory with codebooks of the tiny dataset; scripts run with it as the working
    directory."""
    return codebooks_in(tmp_path_factory.mktemp("digstone"), tiny_codebooks)


def flat(margin: float, n: int) -> torch.Tensor:
    """The paper's margins: ``margin`` for every action but a_D."""
    return digstone.margin_matrix(np.zeros((n, 64)), margin, by_distance=False)


def test_larmi_loss_hand_computed():
    q = torch.tensor([[1.0, 0.5, 0.2], [1.0, 0.5, 0.2]])
    # row 0, a_D = 0: max(1 + 0, 0.5 + 0.8, 0.2 + 0.8) - 1 = 0.3;
    # row 1, a_D = 1: max(1.8, 0.5, 1.0) - 0.5 = 1.3
    assert torch.isclose(
        digstone.larmi_loss(q, torch.tensor([0, 1]), flat(0.8, 3)), torch.tensor(0.8)
    )
    assert torch.isclose(
        digstone.larmi_loss(q[:1], torch.tensor([0]), flat(0.8, 3)), torch.tensor(0.3)
    )


def test_larmi_margin_behaviour():
    q = torch.tensor([[2.0, 1.0, 0.0]])
    # a_D leads by more than the margin
    assert digstone.larmi_loss(q, torch.tensor([0]), flat(0.8, 3)).item() == 0.0
    # but not by 1.5
    assert torch.isclose(digstone.larmi_loss(q, torch.tensor([0]), flat(1.5, 3)), torch.tensor(0.5))
    assert torch.isclose(
        digstone.larmi_loss(q, torch.tensor([2]), flat(0.0, 3)), torch.tensor(2.0)
    )  # T=0: max - Q(a_D)
    equal = torch.zeros(1, 60)
    # all tied: T
    assert torch.isclose(
        digstone.larmi_loss(equal, torch.tensor([7]), flat(0.8, 60)), torch.tensor(0.8)
    )
    q = torch.tensor([[1.0, 1.2, 0.0]], requires_grad=True)
    digstone.larmi_loss(q, torch.tensor([0]), flat(0.8, 3)).backward()
    assert q.grad.tolist() == [[-1.0, 1.0, 0.0]]  # raise a_D, lower the strongest rival only


def test_distance_margins_merge_near_duplicate_actions():
    # Two near-identical centroids (one behaviour, camera jitter apart) and one far away.
    codebook = np.zeros((3, 64), np.float32)
    codebook[1, 0], codebook[2, 1] = 0.01, 1.0
    margins = digstone.margin_matrix(codebook, 0.8, by_distance=True)
    assert margins.diagonal().tolist() == [0.0, 0.0, 0.0]
    assert margins[0, 1] < 0.02 and torch.isclose(margins[0, 2], torch.tensor(0.8))
    # The demonstrator picks the duplicates 30% + 30% of the time and the far action 40% in one
    # state: with the paper's flat margin, tied values are optimal (raising the pair by d costs
    # (1 - 2 * 0.3) * d); with distance margins raising the pair lowers the expected loss, so argmax
    # picks the behaviour seen 60% of the time.
    demo = torch.tensor([0] * 3 + [1] * 3 + [2] * 4)
    tied, pair_up = torch.zeros(10, 3), torch.tensor([[0.1, 0.1, 0.0]]).repeat(10, 1)
    assert digstone.larmi_loss(pair_up, demo, flat(0.8, 3)) > digstone.larmi_loss(
        tied, demo, flat(0.8, 3)
    )
    assert digstone.larmi_loss(pair_up, demo, margins) < digstone.larmi_loss(tied, demo, margins)


def test_larmi_training_separates_demo_actions():
    torch.manual_seed(0)
    net = digstone.QNetwork(frame_stack=1, n_actions=60, channels=[4, 8, 8], hidden=32)
    frames = torch.randint(0, 256, (32, 1, 64, 64), dtype=torch.uint8)
    labels = torch.randint(0, 60, (32,))
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(150):
        loss = digstone.larmi_loss(net(frames), labels, flat(0.8, 60))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.1 and (net(frames).argmax(1) == labels).float().mean() > 0.9


def test_digstone_trains_loads_acts_and_refuses_mismatch(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    metrics = digstone.train(
        digstone.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                "ds.pt",
                "--run-name",
                "smoke",
                "--epochs",
                "2",
                "--channels",
                "4",
                "8",
                "8",
                "--hidden",
                "16",
                "--frame-stack",
                "2",
                "--threads",
                "1",
                "--eval-episodes",
                "2",
                "--eval-max-steps",
                "10",
            ]
        )
    )
    assert metrics["env_frames"] == 0 and metrics["n_train"] > 0 and len(metrics["history"]) == 2
    assert (
        metrics["eval_env_frames"] == 2 * 2 * 10
        and 0 <= metrics["eval"]["digstone"]["success_rate"] <= 1
    )
    assert (workdir / "runs" / "smoke" / "digstone.json").exists()
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = digstone.load_policy("ds.pt", expect={"codebook_fingerprint": codebooks.fingerprint})
    obs = {
        "pov": np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8),
        "vector": np.zeros((3, 64), np.float32),
    }
    actions = policy.act(obs)
    assert actions.shape == (3, 64) and np.abs(actions).max() <= 1.05
    assert all(any(np.array_equal(a, c) for c in codebooks.discrete_actions) for a in actions)
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        digstone.load_policy("ds.pt", expect={"codebook_fingerprint": "other"})
    with pytest.raises(seihai.ArtifactMismatchError, match="obf_key"):
        digstone.load_policy("ds.pt", expect={"obf_key": codebooks.meta["obf_key"] + 1})
    with pytest.raises(seihai.ArtifactMismatchError, match="script"):
        choptree.load_policy("ds.pt")
    # the file records the precision it trained in, and acts in it
    recorded = seihai.load_artifact("ds.pt")[1]["flags"]["precision"]
    assert recorded in ("float32", "bfloat16") and policy.model.low_precision == (
        recorded == "bfloat16"
    )


def test_bfloat16_body_returns_float32_values_close_to_float32():
    low = digstone.QNetwork(1, 60, [8, 16, 16], 32, precision="bfloat16")
    full = digstone.QNetwork(1, 60, [8, 16, 16], 32)
    full.load_state_dict(low.state_dict())
    frames = torch.randint(0, 256, (6, 1, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        q, q_full = low(frames), full(frames)
    assert q.dtype == torch.float32 and not torch.equal(q, q_full)
    torch.testing.assert_close(q, q_full, rtol=0.05, atol=0.02)


def test_policy_samples_softmax_of_values_and_is_greedy_at_zero_temperature():
    torch.manual_seed(0)
    net = digstone.QNetwork(frame_stack=1, n_actions=4, channels=[4, 8, 8], hidden=16)
    codebook = np.eye(4, 64, dtype=np.float32)
    every = np.ones(4, dtype=bool)
    obs = {"pov": np.random.default_rng(0).integers(0, 256, (256, 64, 64, 3), dtype=np.uint8)}
    greedy = digstone.DigStonePolicy(net, codebook, every, 1, "cpu", temperature=0.0, seed=0)
    best = greedy.values(obs).argmax(axis=1)
    assert (greedy.act(obs).argmax(axis=1) == best).all()
    cold = digstone.DigStonePolicy(net, codebook, every, 1, "cpu", temperature=1e-6, seed=0)
    assert (cold.act(obs).argmax(axis=1) == best).all()
    hot = digstone.DigStonePolicy(net, codebook, every, 1, "cpu", temperature=1e6, seed=0)
    assert len(np.unique(hot.act(obs).argmax(axis=1))) == 4  # near-uniform over the 4 actions


def test_policy_acts_only_among_allowed_actions():
    torch.manual_seed(0)
    net = digstone.QNetwork(frame_stack=1, n_actions=4, channels=[4, 8, 8], hidden=16)
    codebook = np.eye(4, 64, dtype=np.float32)
    obs = {"pov": np.random.default_rng(0).integers(0, 256, (256, 64, 64, 3), dtype=np.uint8)}
    allowed = np.array([True, False, True, False])
    for temperature in (0.0, 1e6):
        policy = digstone.DigStonePolicy(
            net, codebook, allowed, 1, "cpu", temperature=temperature, seed=0
        )
        chosen = policy.act(obs).argmax(axis=1)
        assert set(chosen.tolist()) <= {0, 2}
        if temperature == 0:  # the best allowed action, not the best of all
            q = policy.values(obs)
            assert (chosen == np.where(q[:, 0] >= q[:, 2], 0, 2)).all()
        only_three = policy.act(obs, allowed=np.array([False, False, False, True])).argmax(axis=1)
        assert (only_three == 3).all()


def test_action_support_keeps_actions_of_at_least_the_share():
    actions = np.array([0] * 90 + [1] * 9 + [2])
    assert seihai.action_support(actions, 4, 0.05).tolist() == [True, True, False, False]
    assert seihai.action_support(actions, 4, 0.0).all()
    with pytest.raises(ValueError, match="lower the share"):
        seihai.action_support(actions, 4, 0.95)


def test_common_actions_are_those_enough_demos_take_however_rarely():
    # demo 0 takes action 2 once in 100 steps, demo 1 once too, demo 2 never; action 3 only demo 2
    actions = np.array([0] * 99 + [2] + [1] * 99 + [2] + [0] * 99 + [3])
    trajectory = np.repeat([0, 1, 2], 100)
    assert seihai.action_support(actions, 4, 0.05)[2] == np.False_
    assert seihai.common_actions(actions, trajectory, 4, 0.5).tolist() == [True, False, True, False]
    assert seihai.common_actions(actions, trajectory, 4, 1.0).tolist() == [False] * 4
    assert not seihai.common_actions(actions, trajectory, 4, 0.0).any()
