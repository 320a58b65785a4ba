"""mineworld.data: minerl.data's API and semantics, the fast paths, provenance checks, errors that
name the file, and real MineRL data (recording.mp4 with minerl's frame alignment)."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from mineworld import data

OD = "MineRLObtainDiamondVectorObf-v0"
LENGTHS = (5, 9, 3, 12, 7, 4)  # trajectory i has LENGTHS[i] steps


def write_trajectory(
    env_dir: Path, name: str, n: int, tag: int, pov: bool = True, **metadata
) -> None:
    """One trajectory with np.savez_compressed (not the writer under test):
    obs_vector[t] = (t, tag, ...), action_vector[t] = (t + 0.5, tag, ...), reward[t] = 100 tag + t,
    pov[t] filled with t % 256."""
    directory = env_dir / name
    directory.mkdir(parents=True)
    steps = np.arange(n + 1, dtype=np.float32)
    vector = np.zeros((n + 1, 64), np.float32)
    vector[:, 0], vector[:, 1] = steps, tag
    action = np.zeros((n, 64), np.float32)
    action[:, 0], action[:, 1] = steps[:-1] + 0.5, tag
    arrays = {
        "reward": (100 * tag + steps[:-1]).astype(np.float32),
        "action$vector": action,
        "observation$vector": vector,
    }
    if pov:
        arrays["observation$pov"] = np.broadcast_to(
            (np.arange(n + 1) % 256).astype(np.uint8)[:, None, None, None], (n + 1, 64, 64, 3)
        )
    np.savez_compressed(directory / "rendered.npz", **arrays)
    meta = {
        "success": False,
        "duration_steps": n,
        "total_reward": float(arrays["reward"].sum()),
        "stream_name": name,
        **metadata,
    }
    (directory / "metadata.json").write_text(json.dumps(meta))


@pytest.fixture
def root(tmp_path: Path) -> Path:
    """A mineworld-made ObtainDiamond dataset with the trajectories of ``LENGTHS`` (names
    t0..t5)."""
    env_dir = tmp_path / OD
    for i, n in enumerate(LENGTHS):
        write_trajectory(env_dir, f"t{i}", n, tag=i)
    (env_dir / "dataset.json").write_text(
        json.dumps(
            {
                "env_id": "mineworld/ObtainDiamondVectorObf-v0",
                "obf_key": 4,
                "texture_key": 1,
                "made_with": {},
            }
        )
    )
    return tmp_path


# ---------------------------------------------------------------------- make
def test_make_takes_both_names_and_falls_back_to_minerl_data_root(root, monkeypatch):
    assert (
        data.make("mineworld/ObtainDiamondVectorObf-v0", root).data_dir
        == data.make(OD, str(root)).data_dir
    )
    monkeypatch.setenv("MINERL_DATA_ROOT", str(root))
    assert data.make(OD).get_trajectory_names() == [f"t{i}" for i in range(len(LENGTHS))]
    monkeypatch.delenv("MINERL_DATA_ROOT")
    with pytest.raises(data.DatasetError, match="MINERL_DATA_ROOT is not set"):
        data.make(OD)
    with pytest.raises(data.DatasetError, match=str(root / "MineRLTreechopVectorObf-v0")):
        data.make("MineRLTreechopVectorObf-v0", root)
    with pytest.raises(ValueError, match="unknown dataset environment"):
        data.make("MineRLNavigate-v0", root)


# ---------------------------------------------------------------------- minerl.data's API
def test_load_data_yields_minerl_sarsd_tuples(root):
    pipe = data.make(OD, root)
    steps = list(pipe.load_data("t1", include_metadata=True))
    assert len(steps) == LENGTHS[1]
    for t, (obs, act, reward, next_obs, done, meta) in enumerate(steps):
        assert set(obs) == {"pov", "vector"} and set(act) == {"vector"}
        assert (
            obs["vector"][0] == t and next_obs["vector"][0] == t + 1 and act["vector"][0] == t + 0.5
        )
        assert (
            obs["pov"].shape == (64, 64, 3)
            and obs["pov"][0, 0, 0] == t
            and next_obs["pov"][0, 0, 0] == t + 1
        )
        assert reward == 100 + t and done == (t == LENGTHS[1] - 1)
        assert meta["stream_name"] == "t1"
    skipped = list(pipe.load_data("t1", skip_interval=2))
    assert [s[0]["vector"][0] for s in skipped] == [0, 3, 6] and len(skipped[0]) == 5


def test_batch_iter_runs_rows_through_whole_trajectories_as_minerl(root):
    pipe = data.make(OD, root)
    batches = list(pipe.batch_iter(batch_size=2, seq_len=4, num_epochs=1, seed=3))
    assert batches
    for obs, act, reward, next_obs, done in batches:
        assert obs["pov"].shape == (2, 4, 64, 64, 3) and obs["vector"].shape == (2, 4, 64)
        assert act["vector"].shape == (2, 4, 64) and reward.shape == (2, 4) and done.shape == (2, 4)
        assert next_obs["pov"].shape == (2, 4, 64, 64, 3) and done.dtype == bool
        np.testing.assert_array_equal(next_obs["vector"][..., 0], obs["vector"][..., 0] + 1)
        np.testing.assert_array_equal(reward, 100 * obs["vector"][..., 1] + obs["vector"][..., 0])
    # Each row is a stream: steps follow on, and after a done the next trajectory starts at step 0.
    for row in range(2):
        step = np.concatenate([b[0]["vector"][row, :, 0] for b in batches])
        tag = np.concatenate([b[0]["vector"][row, :, 1] for b in batches])
        done = np.concatenate([b[4][row] for b in batches])
        for t in range(1, len(step)):
            if done[t - 1]:
                assert step[t] == 0 and tag[t] != tag[t - 1]
            else:
                assert step[t] == step[t - 1] + 1 and tag[t] == tag[t - 1]
        assert all(done[t] == (step[t] == LENGTHS[int(tag[t])] - 1) for t in range(len(step)))
    # An epoch visits each trajectory at most once; the leftover is dropped as minerl does.
    seen = {
        (int(b[0]["vector"][r, t, 1]), int(b[0]["vector"][r, t, 0]))
        for b in batches
        for r in range(2)
        for t in range(4)
    }
    assert len(seen) == 4 * 2 * len(batches) <= sum(LENGTHS)
    again = list(pipe.batch_iter(batch_size=2, seq_len=4, num_epochs=1, seed=3))
    assert all(np.array_equal(a[0]["vector"], b[0]["vector"]) for a, b in zip(batches, again))
    three = list(pipe.batch_iter(batch_size=2, seq_len=4, num_epochs=3, seed=3))
    assert len(three) > len(batches)
    assert all(np.array_equal(a[0]["vector"], b[0]["vector"]) for a, b in zip(batches, three))


def test_batch_iter_refuses_a_dataset_too_small_to_fill_a_batch(root):
    with pytest.raises(data.DatasetError, match="too few"):
        next(data.make(OD, root).batch_iter(batch_size=len(LENGTHS) + 1, seq_len=2))


# ---------------------------------------------------------------------- fast paths
def test_load_trajectory_arrays(root):
    traj = data.make(OD, root).load_trajectory("t3")
    assert len(traj) == LENGTHS[3] and traj.pov.shape == (LENGTHS[3] + 1, 64, 64, 3)
    assert traj.obs_vector.dtype == traj.action_vector.dtype == traj.reward.dtype == np.float32
    np.testing.assert_array_equal(traj.obs_vector[:, 0], np.arange(LENGTHS[3] + 1))
    assert data.make(OD, root).load_trajectory("t3", include_pov=False).pov is None


def test_transitions_concatenate_selected_steps(root):
    pipe = data.make(OD, root)
    every = pipe.transitions()
    assert set(every) == {
        "obs_vector",
        "action_vector",
        "reward",
        "next_obs_vector",
        "done",
        "trajectory",
        "step",
    }
    assert len(every["reward"]) == sum(LENGTHS) and every["done"].sum() == len(LENGTHS)
    np.testing.assert_array_equal(every["obs_vector"][:, 0], every["step"])
    np.testing.assert_array_equal(every["obs_vector"][:, 1], every["trajectory"])
    np.testing.assert_array_equal(every["next_obs_vector"][:, 0], every["step"] + 1)
    np.testing.assert_array_equal(
        every["done"], every["step"] == np.take(LENGTHS, every["trajectory"]) - 1
    )

    picked = pipe.transitions(["t3", "t0"], step_range=(3, 5), include_pov=True)
    # indices into the names given
    np.testing.assert_array_equal(picked["trajectory"], [0, 0, 1, 1])
    np.testing.assert_array_equal(picked["obs_vector"][:, 1], [3, 3, 0, 0])
    np.testing.assert_array_equal(picked["step"], [3, 4, 3, 4])
    np.testing.assert_array_equal(picked["pov"][:, 0, 0, 0], [3, 4, 3, 4])
    np.testing.assert_array_equal(picked["next_pov"][:, 0, 0, 0], [4, 5, 4, 5])
    assert picked["done"].tolist() == [False, False, False, True]  # t0 has 5 steps

    last_two = pipe.transitions(step_range=lambda traj: (len(traj) - 2, None))
    assert len(last_two["step"]) == 2 * len(LENGTHS) and last_two["done"].sum() == len(LENGTHS)
    empty = pipe.transitions(step_range=(50, 60), include_pov=True)
    assert empty["obs_vector"].shape == (0, 64) and empty["pov"].shape == (0, 64, 64, 3)


# ---------------------------------------------------------------------- provenance
def test_env_kwargs_and_mismatch_refusal(root):
    pipe = data.make(OD, root)
    assert pipe.env_kwargs == {
        "env_id": "mineworld/ObtainDiamondVectorObf-v0",
        "obf_key": 4,
        "texture_key": 1,
    }
    pipe.check_env_kwargs(
        env_id="mineworld/ObtainDiamondDenseVectorObf-v0", obf_key=4, texture_key=1
    )
    dataset_json = str(root / OD / "dataset.json")
    with pytest.raises(data.DatasetError, match=f"{dataset_json}.*obf_key=4.*obf_key=0"):
        pipe.check_env_kwargs(obf_key=0)
    with pytest.raises(data.DatasetError, match="texture_key=1"):
        pipe.check_env_kwargs(texture_key=2)
    with pytest.raises(data.DatasetError, match="MineRLObtainDiamondVectorObf-v0"):
        pipe.check_env_kwargs(env_id="MineRLObtainDiamondVectorObf-v0")


def test_fingerprint_is_stable_and_sensitive(root, tmp_path_factory):
    fingerprint = data.make(OD, root).fingerprint()
    copy = tmp_path_factory.mktemp("copy")
    shutil.copytree(root / OD, copy / OD)
    assert data.make(OD, copy).fingerprint() == fingerprint  # paths and times do not count
    shutil.rmtree(copy / OD / "t2")
    assert data.make(OD, copy).fingerprint() != fingerprint
    info = json.loads((root / OD / "dataset.json").read_text())
    (root / OD / "dataset.json").write_text(json.dumps({**info, "obf_key": 5}))
    assert data.make(OD, root).fingerprint() != fingerprint


def test_tiny_dataset_reads_back_with_its_provenance(tiny_dataset):
    sparse = data.make("mineworld/ObtainDiamondVectorObf-v0", tiny_dataset)
    dense = data.make("mineworld/ObtainDiamondDenseVectorObf-v0", tiny_dataset)
    assert (
        sparse.get_trajectory_names() == dense.get_trajectory_names()
        and len(sparse.get_trajectory_names()) == 3
    )
    a, b = sparse.transitions(include_pov=True), dense.transitions()
    np.testing.assert_array_equal(a["obs_vector"], b["obs_vector"])
    assert a["reward"].sum() <= b["reward"].sum()  # dense pays every increase, sparse firsts only
    assert dense.env_kwargs["env_id"] == "mineworld/ObtainDiamondDenseVectorObf-v0"
    assert sparse.fingerprint() != dense.fingerprint()
    assert sparse.fingerprint() == data.make(OD, tiny_dataset).fingerprint()


# ---------------------------------------------------------------------- bad data
def test_bad_files_raise_errors_naming_them(root):
    env_dir = root / OD
    npz = env_dir / "t0" / "rendered.npz"
    with np.load(npz) as f:
        arrays = dict(f)
    pipe = data.make(OD, root)
    with pytest.raises(data.DatasetError, match=str(env_dir / "nope" / "rendered.npz")):
        pipe.load_trajectory("nope")
    np.savez_compressed(npz, **{k: v for k, v in arrays.items() if k != "action$vector"})
    with pytest.raises(data.DatasetError, match=rf"{npz}: missing keys \['action\$vector'\]"):
        pipe.load_trajectory("t0")
    np.savez_compressed(npz, **{**arrays, "observation$vector": arrays["observation$vector"][:-1]})
    shape_error = rf"{npz}: 'observation\$vector' has shape \(5, 64\), expected \(6, 64\)"
    with pytest.raises(data.DatasetError, match=shape_error):
        pipe.load_trajectory("t0")
    np.savez_compressed(npz, **{**arrays, "observation$pov": arrays["observation$pov"][:3]})
    with pytest.raises(data.DatasetError, match=rf"{npz}: 'observation\$pov'"):
        list(pipe.load_data("t0"))
    npz.write_bytes(b"not a zip")
    with pytest.raises(data.DatasetError, match=f"{npz}: cannot read"):
        pipe.transitions(["t0"])
    os.remove(env_dir / "t1" / "metadata.json")
    with pytest.raises(data.DatasetError, match=str(env_dir / "t1" / "metadata.json")):
        pipe.load_trajectory("t1")
    (env_dir / "dataset.json").write_text(
        json.dumps({"env_id": "mineworld/ObtainDiamondVectorObf-v0"})
    )
    with pytest.raises(data.DatasetError, match=f"{env_dir / 'dataset.json'}: missing keys"):
        data.make(OD, root)


# ---------------------------------------------------------------------- real MineRL data
COUNT, LOADING = 20, 6  # video frames, of which the first LOADING show the client loading


def indexed_frames(path: str) -> np.ndarray:
    """Stand-in video reader: frame i is filled with 10 i, so a pov pixel names its frame."""
    return np.broadcast_to(
        (10 * np.arange(COUNT, dtype=np.uint8))[:, None, None, None], (COUNT, 64, 64, 3)
    )


@pytest.fixture
def minerl_root(tmp_path: Path) -> Path:
    """Real MineRL's layout: no pov in rendered.npz, recording.mp4 beside it, no dataset.json."""
    env_dir = tmp_path / OD
    write_trajectory(
        env_dir, "v3_real-1", COUNT - LOADING - 1, tag=0, pov=False, true_video_frame_count=COUNT
    )
    (env_dir / "v3_real-1" / "recording.mp4").write_bytes(b"stand-in")
    return tmp_path


def test_real_minerl_video_alignment(minerl_root):
    pipe = data.make(OD, minerl_root, video_reader=indexed_frames)
    traj = pipe.load_trajectory("v3_real-1")
    n = COUNT - LOADING - 1
    assert traj.pov.shape == (n + 1, 64, 64, 3) and traj.pov.dtype == np.uint8
    # state t is frame LOADING + t; the last state repeats the frame before it, as minerl's loader
    # does
    np.testing.assert_array_equal(traj.pov[:n, 0, 0, 0], 10 * (LOADING + np.arange(n)))
    assert traj.pov[n, 0, 0, 0] == traj.pov[n - 1, 0, 0, 0]
    first = next(pipe.load_data("v3_real-1"))
    assert first[0]["pov"][0, 0, 0] == 10 * LOADING and first[3]["pov"][0, 0, 0] == 10 * (
        LOADING + 1
    )
    assert pipe.env_kwargs == {"env_id": OD}
    with pytest.raises(data.DatasetError, match="real MineRL data records no obf_key"):
        pipe.check_env_kwargs(obf_key=0)
    with pytest.raises(data.DatasetError, match="mineworld/ObtainDiamondVectorObf-v0"):
        pipe.check_env_kwargs(env_id="mineworld/ObtainDiamondVectorObf-v0")
    pipe.check_env_kwargs(env_id=OD)


def test_align_frames_refuses_a_short_video():
    frames = indexed_frames("x")[: COUNT - 1]
    with pytest.raises(
        data.DatasetError, match="recording.mp4: 19 frames, true_video_frame_count=20"
    ):
        data.align_frames(frames, 10, COUNT, "recording.mp4")
    with pytest.raises(data.DatasetError, match="30 states"):
        data.align_frames(indexed_frames("x"), 30, COUNT, "recording.mp4")


def test_real_minerl_metadata_without_frame_count_is_refused(minerl_root):
    meta_path = minerl_root / OD / "v3_real-1" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    del meta["true_video_frame_count"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(data.DatasetError, match=f"{meta_path}: no 'true_video_frame_count'"):
        data.make(OD, minerl_root, video_reader=indexed_frames).load_trajectory("v3_real-1")


def test_default_video_reader_without_opencv_says_how_to_install(minerl_root, monkeypatch):
    monkeypatch.setitem(sys.modules, "cv2", None)  # as if OpenCV were not installed
    with pytest.raises(data.DatasetError, match="requirements-minerl.txt"):
        data.make(OD, minerl_root).load_trajectory("v3_real-1")


def test_opencv_decodes_a_real_mp4_with_minerl_alignment(minerl_root):
    cv2 = pytest.importorskip(
        "cv2", reason="the optional video extra (requirements-minerl.txt) is not installed"
    )
    video = str(minerl_root / OD / "v3_real-1" / "recording.mp4")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"mp4v"), 20, (64, 64))
    colours = [(10 * i, 255 - 10 * i, 128) for i in range(COUNT)]  # RGB
    for r, g, b in colours:
        writer.write(np.full((64, 64, 3), (b, g, r), np.uint8))  # OpenCV writes BGR
    writer.release()
    assert len(data.read_video(video)) == COUNT
    traj = data.make(OD, minerl_root).load_trajectory("v3_real-1")
    want = np.array(colours[LOADING:COUNT], dtype=float)
    want[-1] = want[-2]
    np.testing.assert_allclose(traj.pov.mean(axis=(1, 2)), want, atol=12)  # lossy codec


# ---------------------------------------------------------------------- content, not only existence
def _rewrite(directory: Path, record: bool, **arrays: np.ndarray) -> Path:
    """Replace some arrays of a trajectory's rendered.npz; ``record``: update metadata.json's size
    and sha256 as a writer would (values wrong at the source), else drop them (real MineRL data
    records none)."""
    npz = directory / "rendered.npz"
    with np.load(npz) as f:
        np.savez_compressed(npz, **{**dict(f), **arrays})
    meta = json.loads((directory / "metadata.json").read_text())
    meta.pop(data.NPZ_SHA256_KEY, None), meta.pop(data.NPZ_BYTES_KEY, None)
    if record:
        meta.update(
            {data.NPZ_SHA256_KEY: data.file_sha256(npz), data.NPZ_BYTES_KEY: npz.stat().st_size}
        )
    (directory / "metadata.json").write_text(json.dumps(meta))
    return npz


@pytest.mark.parametrize("record", [True, False])
def test_nan_values_and_a_float_pov_are_refused_on_load(root, record):
    pipe = data.make(OD, root)
    traj = pipe.load_trajectory("t2")
    reward, vectors = traj.reward.copy(), traj.obs_vector.copy()
    reward[1], vectors[2, 7] = np.nan, np.inf
    npz = _rewrite(root / OD / "t2", record, reward=reward)
    with pytest.raises(
        data.DatasetError,
        match=rf"^{npz}: 'reward' has 1 NaN or infinite values \(first in row 1\)",
    ):
        pipe.load_trajectory("t2", include_pov=False)
    _rewrite(root / OD / "t2", record, reward=traj.reward, **{"observation$vector": vectors})
    with pytest.raises(
        data.DatasetError,
        match=r"'observation\$vector' has 1 NaN or infinite values \(first in row 2",
    ):
        pipe.transitions(["t2"])
    _rewrite(
        root / OD / "t2",
        record,
        **{"observation$vector": traj.obs_vector, "observation$pov": traj.pov.astype(np.float32)},
    )
    with pytest.raises(data.DatasetError, match=r"'observation\$pov' is float32, expected uint8"):
        pipe.load_trajectory("t2")
    assert pipe.load_trajectory("t2", include_pov=False).reward.tolist() == traj.reward.tolist()


def test_a_checksum_in_metadata_catches_a_flipped_bit_and_a_recorded_size_a_truncation(
    tiny_dataset, tmp_path
):
    shutil.copytree(tiny_dataset, tmp_path / "data")
    pipe = data.make(OD, tmp_path / "data")
    name = pipe.get_trajectory_names()[1]
    npz = tmp_path / "data" / OD / name / "rendered.npz"
    meta = pipe.load_trajectory(name, include_pov=False).metadata
    assert (
        meta[data.NPZ_SHA256_KEY] == data.file_sha256(npz)
        and meta[data.NPZ_BYTES_KEY] == npz.stat().st_size
    )
    blob = bytearray(npz.read_bytes())
    blob[-len(blob) // 3] ^= 0x10  # a bit inside a deflated member; only some loaders would read it
    npz.write_bytes(bytes(blob))
    for load in (
        lambda: pipe.load_trajectory(name, include_pov=False),
        lambda: pipe.transitions([name]),
    ):
        with pytest.raises(
            data.DatasetError, match=rf"^{npz}: damaged \({len(blob)} bytes whose sha256"
        ):
            load()
    pipe.fingerprint()  # the size is right: only the content check can tell
    npz.write_bytes(bytes(blob[:-10]))
    with pytest.raises(
        data.DatasetError,
        match=rf"^{npz}: damaged \({len(blob) - 10} bytes, metadata.json records "
        rf"{len(blob)}\)",
    ):
        pipe.fingerprint()


def test_unreadable_json_is_a_dataset_error_naming_it(root):
    (root / OD / "dataset.json").write_text('{"env_id": ')
    with pytest.raises(data.DatasetError, match=rf"^{root / OD / 'dataset.json'}: cannot read"):
        data.make(OD, root)
    (root / OD / "dataset.json").write_text("[1, 2]")
    with pytest.raises(data.DatasetError, match="holds a JSON list, expected an object"):
        data.make(OD, root)
