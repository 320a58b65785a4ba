"""choptree.py: the SQIL target, the frame stack, demo truncation, and a CleanRL-like smoke run on
the tiny real dataset (train with tiny flags, load the checkpoint, act in the box, refuse
mismatches, same seed same run)."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn
from conftest import codebooks_in

import choptree
import digstone
import mineworld.data
import seihai

TINY_FLAGS = [
    "--total-steps",
    "192",
    "--num-envs",
    "4",
    "--max-episode-steps",
    "16",
    "--learning-starts",
    "32",
    "--train-frequency",
    "16",
    "--target-network-frequency",
    "64",
    "--channels",
    "4",
    "8",
    "8",
    "--hidden",
    "16",
    "--buffer-size",
    "256",
    "--batch-size",
    "8",
    "--frame-stack",
    "2",
    "--frame-skip",
    "2",
    "--threads",
    "1",
]


@pytest.fixture(scope="module")
def workdir(tiny_codebooks, tmp_path_factory):
    """A directory with codebooks of the tiny dataset; scripts run with it as the working
    directory."""
    return codebooks_in(tmp_path_factory.mktemp("choptree"), tiny_codebooks)


def _train(tiny_dataset, out: str, *extra: str) -> dict:
    return choptree.train(
        choptree.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                out,
                "--run-name",
                "smoke",
                *TINY_FLAGS,
                *extra,
            ]
        )
    )


def test_sqil_target_is_reward_plus_discounted_soft_value():
    next_q = torch.tensor([[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    target = choptree.sqil_target(
        next_q,
        reward=torch.tensor([1.0, 0.0, 1.0]),
        done=torch.tensor([0.0, 0.0, 1.0]),
        gamma=0.5,
        alpha=1.0,
    )
    # done: no bootstrap
    expected = [1 + 0.5 * math.log(math.e + math.e**2), 0.5 * math.log(2.0), 1.0]
    assert torch.allclose(target, torch.tensor(expected))
    # A cold temperature makes the soft value the hard max (Q-learning); a hot one adds alpha * log
    # |A|.
    assert torch.allclose(
        choptree.soft_value(next_q[:1], alpha=1e-3), torch.tensor([2.0]), atol=1e-2
    )
    assert torch.allclose(
        choptree.soft_value(next_q[1:2], alpha=10.0), torch.tensor([10 * math.log(2)])
    )


def test_network_shapes_and_reconstruction_target():
    net = choptree.QNetwork(frame_stack=2, n_actions=60, channels=[4, 8, 8], hidden=16)
    frames = torch.randint(0, 256, (3, 2, 64, 64), dtype=torch.uint8)
    q, reconstruction = net(frames, reconstruct=True)
    assert q.shape == (3, 60) and reconstruction.shape == (3, 32, 32)
    target = choptree.reconstruction_target(frames)
    assert target.shape == (3, 32, 32)
    # newest frame, 2x2 mean
    assert torch.isclose(target[0, 0, 0], frames[0, 1, :2, :2].float().mean() / 255)


def test_decoder_channels_set_the_reconstruction_head_and_old_records_keep_theirs():
    def head_widths(net: choptree.QNetwork) -> list[int]:
        return [
            m.out_channels for m in net.reconstruction_head if isinstance(m, nn.ConvTranspose2d)
        ]

    args = choptree.parse_args(["--channels", "4", "8", "12", "--decoder-channels", "6", "2"])
    assert head_widths(choptree.make_network(args, n_actions=5)) == [6, 2, 1]
    # a record from before the flag: the head widened as the convs, c2 then c1
    old = {k: v for k, v in vars(args).items() if k != "decoder_channels"}
    assert head_widths(choptree.make_network(choptree.recorded_flags(old), 5)) == [8, 4, 1]
    default = choptree.make_network(choptree.parse_args([]), n_actions=5)
    assert head_widths(default) == [64, 32, 1]  # c2, c1 of the default --channels 32 64 64


def test_the_network_is_channels_last_and_computes_what_channels_first_weights_do():
    args = choptree.parse_args(
        ["--channels", "4", "8", "8", "--hidden", "16", "--precision", "float32"]
    )
    net = choptree.make_network(args, n_actions=60)
    convs = [m for m in net.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))]
    assert convs and all(m.weight.is_contiguous(memory_format=torch.channels_last) for m in convs)
    # the same weights in the default layout
    channels_first = choptree.QNetwork(
        args.frame_stack, 60, args.channels, args.hidden, decoder_channels=args.decoder_channels
    )
    channels_first.load_state_dict(net.state_dict())
    assert not channels_first.encoder[2].weight.is_contiguous(memory_format=torch.channels_last)
    frames = torch.randint(0, 256, (5, 1, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        q, reconstruction = net(frames, reconstruct=True)
        q_first, reconstruction_first = channels_first(frames, reconstruct=True)
    torch.testing.assert_close(q, q_first, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(reconstruction, reconstruction_first, rtol=1e-5, atol=1e-6)


def test_bfloat16_runs_the_body_in_bfloat16_and_returns_float32():
    flags = ["--channels", "8", "16", "16", "--hidden", "32"]
    low = choptree.make_network(choptree.parse_args([*flags, "--precision", "bfloat16"]), 60)
    full = choptree.make_network(choptree.parse_args([*flags, "--precision", "float32"]), 60)
    full.load_state_dict(low.state_dict())
    frames = torch.randint(0, 256, (6, 1, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        q, reconstruction = low(frames, reconstruct=True)
        q_full, reconstruction_full = full(frames, reconstruct=True)
    assert q.dtype == reconstruction.dtype == torch.float32
    assert not torch.equal(q, q_full)  # the body did round to bfloat16
    torch.testing.assert_close(q, q_full, rtol=0.05, atol=0.02)
    torch.testing.assert_close(reconstruction, reconstruction_full, rtol=0.05, atol=0.02)
    # a training step under bfloat16 moves the float32 weights
    args = choptree.parse_args([*flags, "--precision", "bfloat16"])
    target = choptree.make_network(args, 60)
    optimizer = torch.optim.Adam(low.parameters(), lr=1e-3)
    before = low.advantage.weight.detach().clone()
    batch = choptree.Batch(
        frames,
        torch.zeros(6, 64),
        torch.arange(6),
        torch.ones(6),
        frames,
        torch.zeros(6, 64),
        torch.zeros(6),
    )
    td_loss, recon_loss, _ = choptree.gradient_step(low, target, optimizer, batch, args)
    assert low.encoder[0].weight.dtype == torch.float32 and td_loss.dtype == torch.float32
    assert not torch.equal(low.advantage.weight, before)


def test_precision_auto_follows_the_device_and_old_files_read_as_float32(monkeypatch):
    assert not seihai.has_native_bfloat16("meta")
    monkeypatch.setattr(seihai.flags, "has_native_bfloat16", lambda device: False)
    assert choptree.parse_args([]).precision == "float32"
    monkeypatch.setattr(seihai.flags, "has_native_bfloat16", lambda device: True)
    assert choptree.parse_args([]).precision == "bfloat16"
    assert choptree.parse_args(["--precision", "float32"]).precision == "float32"
    assert choptree.recorded_flags({"frame_stack": 1}).precision == "float32"


def test_native_bfloat16_is_read_from_the_cpu_flags(monkeypatch):
    for flags, native in (("fpu avx512f avx512_bf16 sse", True), ("fpu avx2 sse", False)):
        monkeypatch.setattr(seihai.flags.Path, "read_text", lambda self, flags=flags: flags)
        assert seihai.has_native_bfloat16("cpu") is native
    with pytest.raises(ValueError, match="'auto'"):
        choptree.QNetwork(1, 60, [4, 8, 8], 16, precision="auto")


def test_grey_is_the_luma_formula():
    pov = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    pov[0, 0, 0] = 255  # the largest sum must not overflow
    expected = (pov.astype(np.int64) @ seihai.GREY.astype(np.int64)) // 256
    assert np.array_equal(seihai.grey(pov), expected) and seihai.grey(pov).dtype == np.uint8


def test_frame_stack_shifts_and_restarts_rows():
    stack = seihai.FrameStack(3)
    # the luma weights sum to 1: grey == value
    pov = lambda value: np.full((2, 64, 64, 3), value, np.uint8)  # noqa: E731
    first = stack.push(pov(10))
    assert first.shape == (2, 3, 64, 64) and (first[:, :, 0, 0] == 10).all()
    second = stack.push(pov(100), reset_mask=np.array([False, True]))
    assert second[0, :, 0, 0].tolist() == [10, 10, 100] and second[1, :, 0, 0].tolist() == [
        100,
        100,
        100,
    ]


def test_obtain_diamond_demos_are_cut_before_the_first_planks(tiny_dataset):
    pipe = mineworld.data.make(seihai.OBTAIN_DIAMOND, data_dir=tiny_dataset)
    codebook = np.random.default_rng(0).uniform(-1, 1, (60, 64)).astype(np.float32)
    demos = choptree.demo_transitions(
        pipe, codebook, frame_stack=1, frame_skip=1, truncate_before_planks=True
    )
    expected = 0
    for name in pipe.get_trajectory_names():
        reward = np.rint(pipe.load_trajectory(name, include_pov=False).reward).astype(int)
        planks = np.flatnonzero(reward & choptree.PLANKS)
        expected += int(planks[0]) if planks.size else len(reward)
    assert 0 < demos.size == expected
    full = choptree.demo_transitions(
        pipe, codebook, frame_stack=1, frame_skip=2, truncate_before_planks=False
    )
    assert full.size == sum(
        len(pipe.load_trajectory(n, include_pov=False)) // 2 for n in pipe.get_trajectory_names()
    )


def test_choptree_trains_loads_acts_and_refuses_mismatch(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    metrics = _train(tiny_dataset, "ct.pt", "--eval-episodes", "2", "--eval-max-steps", "8")
    assert metrics["env_frames"] >= 192 and metrics["losses"] and metrics["episodes"]
    assert {e["stage"] for e in metrics["episodes"]} == {"treechop", "obtain_diamond"}
    assert metrics["eval_env_frames"] == 8 * 2 * 4  # 2 episodes x 8 steps x 4 variants
    assert (workdir / "runs" / "smoke" / "choptree.json").exists()
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = choptree.load_policy(
        "ct.pt",
        expect={
            "codebook_fingerprint": codebooks.fingerprint,
            "obf_key": codebooks.meta["obf_key"],
        },
    )
    obs = {
        "pov": np.random.default_rng(0).integers(0, 256, (5, 64, 64, 3), dtype=np.uint8),
        "vector": np.zeros((5, 64), np.float32),
    }
    actions = policy.act(obs, np.ones(5, bool))
    assert actions.shape == (5, 64) and np.abs(actions).max() <= 1.05
    assert all(any(np.array_equal(a, c) for c in codebooks.discrete_actions) for a in actions)
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        choptree.load_policy("ct.pt", expect={"codebook_fingerprint": "other"})
    with pytest.raises(seihai.ArtifactMismatchError, match="obf_key"):
        choptree.load_policy("ct.pt", expect={"obf_key": codebooks.meta["obf_key"] + 1})
    with pytest.raises(seihai.ArtifactMismatchError, match="script"):
        digstone.load_policy("ct.pt")


def test_choptree_same_seed_same_run(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    runs = [_train(tiny_dataset, f"ct{i}.pt", "--eval-episodes", "0") for i in range(2)]
    assert (
        runs[0]["episodes"] == runs[1]["episodes"]
        and runs[0]["losses"][-1]["td_loss"] == runs[1]["losses"][-1]["td_loss"]
    )
    weights = [choptree.load_policy(f"ct{i}.pt").model.state_dict() for i in range(2)]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_minerl_env_ids_with_mineworld_data_are_refused_by_name(tiny_dataset, workdir, monkeypatch):
    monkeypatch.chdir(workdir)
    with pytest.raises(mineworld.data.DatasetError, match="MineRLObtainDiamondDenseVectorObf-v0"):
        _train(tiny_dataset, "never.pt", "--env-id", seihai.OBTAIN_DIAMOND_DENSE)
    with pytest.raises(mineworld.data.DatasetError, match="MineRLTreechopVectorObf-v0"):
        _train(tiny_dataset, "never.pt", "--treechop-env-id", seihai.TREECHOP)
    assert not (workdir / "never.pt").exists()


def test_choptree_streams_metrics_and_films_its_evaluation(workdir, tiny_dataset, monkeypatch):
    pytest.importorskip("PIL", reason="Pillow is in requirements-viz.txt")
    monkeypatch.chdir(workdir)
    metrics = _train(
        tiny_dataset,
        "ct_video.pt",
        "--eval-episodes",
        "0",
        "--eval-max-steps",
        "8",
        "--run-name",
        "smoke_video",
        "--capture-video",
    )
    curves = seihai.read_metrics(workdir / "runs" / "smoke_video")
    assert {
        "charts/episodic_return",
        "charts/SPS",
        "losses/td_loss",
        "losses/recon_loss",
        "losses/q_demo",
        "losses/q_agent",
    } <= set(curves)
    assert curves["charts/episodic_return"][1].tolist() == [e["logs"] for e in metrics["episodes"]]
    # 8 steps, actions repeated in pairs, the start frame included
    for stage in ("treechop", "obtain_diamond"):
        assert [v["frames"] for v in metrics["videos"][stage]] == [9] * 3
        paths = [Path(v["path"]) for v in metrics["videos"][stage]]
        assert all(
            p.resolve().parent == workdir / "videos" / "smoke_video" / stage and p.exists()
            for p in paths
        )


def test_demo_stacks_are_every_skipth_observation_with_its_vector(tiny_dataset):
    pipe = mineworld.data.make(seihai.OBTAIN_DIAMOND, data_dir=tiny_dataset)
    actions = np.random.default_rng(0).uniform(-1, 1, (73, 64)).astype(np.float32)
    demos = choptree.demo_transitions(
        pipe, actions, frame_stack=3, frame_skip=2, truncate_before_planks=False
    )
    traj = pipe.load_trajectory(pipe.get_trajectory_names()[0])
    frames, vector, action, next_frames, next_vector, done = (
        *demos.stacks(demos.obs[:10]),
        demos.action[:10],
        *demos.stacks(demos.next_obs[:10]),
        demos.done[:10],
    )
    for i in range(10):
        t = 2 * i
        history = np.clip(t + 2 * np.arange(-2, 1), 0, None)
        assert np.array_equal(frames[i], seihai.grey(traj.pov[history]))
        assert np.array_equal(next_frames[i], seihai.grey(traj.pov[history + 2]))
        assert np.array_equal(vector[i], traj.obs_vector[t]) and np.array_equal(
            next_vector[i], traj.obs_vector[t + 2]
        )
    assert np.array_equal(
        action, seihai.nearest_codebook_action(traj.action_vector[0:20:2], actions)
    )
    assert not done.any()


def test_agent_replay_stacks_match_the_frame_stack_through_resets_and_wraparound():
    """The training loop's index stacks give the frames FrameStack gives, and every transition still
    in the ring keeps its own frames after both rings wrapped around several times."""
    rng = np.random.default_rng(0)
    n, k, capacity = 3, 3, 10
    agent = seihai.FrameStackReplay(capacity, seihai.agent_observation_capacity(capacity, n, k), k)
    reference = seihai.FrameStack(k)

    def observe():
        pov = rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8)
        return {"pov": pov, "vector": rng.normal(size=(n, 64)).astype(np.float32)}

    obs = observe()
    stack, expected_stack = agent.first_stacks(obs), reference.push(obs["pov"])
    expected_vector, kept = obs["vector"], {}
    for _step in range(40):
        frames, vector = agent.stacks(stack)
        assert np.array_equal(frames, expected_stack) and np.array_equal(vector, expected_vector)
        # ended rows: next_obs is the episode's last observation
        next_obs, ended = observe(), rng.random(n) < 0.3
        obs = {
            key: np.where(ended.reshape(-1, *[1] * (v.ndim - 1)), observe()[key], v)
            for key, v in next_obs.items()
        }
        expected_next = np.concatenate(
            [expected_stack[:, 1:], seihai.grey(next_obs["pov"])[:, None]], axis=1
        )
        for row in range(n):
            kept[(agent.cursor + row) % capacity] = (
                expected_stack[row],
                expected_next[row],
                next_obs["vector"][row],
            )
        stack = agent.add_step(stack, np.arange(n), next_obs, ended.astype(np.float32), obs, ended)
        expected_stack, expected_vector = reference.push(obs["pov"], ended), obs["vector"]
        for j, (obs_frames, next_frames, next_vector) in kept.items():
            assert np.array_equal(agent.stacks(agent.obs[j : j + 1])[0][0], obs_frames)
            stored_next, stored_vector = agent.stacks(agent.next_obs[j : j + 1])
            assert np.array_equal(stored_next[0], next_frames) and np.array_equal(
                stored_vector[0], next_vector
            )
    assert agent.size == capacity


def test_flat_sqil_with_obs_vector_trains_loads_and_acts_on_row_subsets(
    workdir, tiny_dataset, monkeypatch
):
    monkeypatch.chdir(workdir)
    metrics = _train(
        tiny_dataset,
        "flat.pt",
        "--treechop-fraction",
        "0",
        "--no-truncate-demos",
        "--action-set",
        "flat",
        "--obs-vector",
        "--eval-episodes",
        "0",
    )
    assert {e["stage"] for e in metrics["episodes"]} == {"obtain_diamond"} and metrics["losses"]
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = choptree.load_policy("flat.pt", expect={"codebook_fingerprint": codebooks.fingerprint})
    assert np.array_equal(policy.actions, codebooks.flat_actions) and len(policy.actions) > 60
    assert policy.model.vector_branch is not None
    rng = np.random.default_rng(0)
    steps = [
        {
            "pov": rng.integers(0, 256, (5, 64, 64, 3), dtype=np.uint8),
            "vector": rng.normal(size=(5, 64)).astype(np.float32),
        }
        for _ in range(2)
    ]
    # The vector is an input: other vectors, other values.
    frames = policy.stack.push(steps[0]["pov"])
    q = [
        policy.model(torch.as_tensor(frames), torch.as_tensor(v))
        for v in (steps[0]["vector"], -steps[0]["vector"])
    ]
    assert not torch.allclose(q[0], q[1])
    # Acting for rows 1 and 3 alone (env_ids) gives what acting for all five gives them: per-env
    # frame stacks.
    whole, subset = (choptree.load_policy("flat.pt") for _ in range(2))
    whole.greedy = subset.greedy = True
    whole.act(steps[0], np.ones(5, bool))
    subset.act(steps[0], np.ones(5, bool))
    rows = np.array([1, 3])
    expected = whole.act(steps[1], np.zeros(5, bool))[rows]
    got = subset.act(seihai.take_rows(steps[1], rows), np.zeros(2, bool), rows)
    assert np.array_equal(got, expected)
    assert all(any(np.array_equal(a, c) for c in codebooks.flat_actions) for a in got)


def test_the_policy_holds_each_choice_for_frame_skip_frames_and_restarts_on_reset():
    args = choptree.parse_args(["--channels", "4", "4", "4", "--hidden", "8", "--frame-skip", "3"])
    actions = np.eye(5, 64, dtype=np.float32)
    policy = choptree.ChopTreePolicy(
        choptree.make_network(args, len(actions)), actions, 1, 3, 1.0, seed=0, device="cpu"
    )
    chose = []
    choose = policy.choose
    policy.choose = lambda frames, *rest: chose.append(len(frames)) or choose(frames, *rest)
    obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": np.zeros((2, 64), np.float32)}
    acted = [policy.act(obs, np.array([t == 0, t == 0 or t == 4]), np.arange(2)) for t in range(6)]
    # env 0 chooses at frames 0 and 3, env 1 at 0, 3 and on its new episode at 4
    assert chose == [2, 2, 1]
    assert all((acted[t][0] == acted[0][0]).all() for t in (1, 2))
    assert (acted[5][1] == acted[4][1]).all()


def _step_after(pool, args, batch):
    """The Q-network's weights and the losses after one gradient step from a seeded start."""
    torch.manual_seed(0)
    q_network, target = choptree.make_network(args, 60), choptree.make_network(args, 60)
    optimizer = choptree.make_optimizer(q_network, args)
    td_loss, recon_loss, q = choptree.gradient_step(q_network, target, optimizer, batch, args, pool)
    return [p.detach().clone() for p in q_network.parameters()], td_loss, recon_loss, q


def test_data_parallel_step_is_the_one_pass_update_and_the_same_every_time():
    flags = ["--channels", "4", "8", "8", "--hidden", "16", "--threads", "2", "--data-parallel"]
    flags += ["--obs-vector"]
    args = choptree.parse_args([*flags, "--precision", "float32"])
    generator = torch.Generator().manual_seed(1)
    frames = torch.randint(0, 256, (2, 7, 1, 64, 64), dtype=torch.uint8, generator=generator)
    vectors = torch.rand(2, 7, 64, generator=generator)
    action = torch.randint(0, 60, (7,), generator=generator)
    reward = (torch.arange(7) < 3).float()
    batch = choptree.Batch(frames[0], vectors[0], action, reward, frames[1], vectors[1], reward)
    threads = torch.get_num_threads()
    pool = seihai.data_parallel_pool(args)  # 2 shards of 4 and 3 rows (an odd minibatch)
    try:
        assert pool is not None and torch.get_num_threads() == 1
        sharded, again = _step_after(pool, args, batch), _step_after(pool, args, batch)
    finally:
        pool.shutdown()
        torch.set_num_threads(threads)
    one_pass = _step_after(None, args, batch)
    for a, b, c in zip(sharded[0], again[0], one_pass[0]):
        assert torch.equal(a, b)  # a seeded run stays the same run
        torch.testing.assert_close(a, c, rtol=1e-5, atol=1e-6)
    for a, c in zip(sharded[1:], one_pass[1:]):
        torch.testing.assert_close(a, c, rtol=1e-5, atol=1e-6)
    assert sharded[3].shape == (7, 60)  # the rows' Q-values in the minibatch's order


def test_data_parallel_only_on_the_cpu_with_threads_to_spare():
    threads = torch.get_num_threads()
    try:
        for flags in (["--threads", "1", "--data-parallel"], ["--threads", "2"]):
            args = choptree.parse_args(flags)
            assert seihai.data_parallel_pool(args) is None
            assert torch.get_num_threads() == args.threads
    finally:
        torch.set_num_threads(threads)
    # a file made before the flag trained in one pass
    assert choptree.recorded_flags({"frame_stack": 1}).data_parallel is False
