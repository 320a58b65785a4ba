"""The dataset writer: MineRL's layout, the data against the env it claims, the shared compressed
bytes, atomic writes and resuming, and the summary."""

from __future__ import annotations

import json
import os
import shutil
import zipfile

import numpy as np
import pytest

from mineworld import data, demos
from mineworld import items as T
from mineworld.demonstrator import Episode
from mineworld.minerl_compat import make_env

ENV_DIRS = (
    "MineRLTreechopVectorObf-v0",
    "MineRLObtainDiamondVectorObf-v0",
    "MineRLObtainDiamondDenseVectorObf-v0",
)
NPZ_KEYS = {"reward", "action$vector", "observation$vector", "observation$pov"}
QUIET = {"log": lambda line: None}


def fake_play(task, world_seed, skill_seed, obf_key=0, texture_key=0) -> Episode:
    """A fast stand-in demonstrator: random arrays of a seeded length, items obtained at known
    steps."""
    rng = np.random.default_rng([world_seed, skill_seed])
    n = int(rng.integers(5, 20))
    names = demos.DATASETS[task]
    return Episode(
        pov=rng.integers(0, 256, (n + 1, 64, 64, 3), dtype=np.uint8),
        obs_vector=rng.uniform(-1, 1, (n + 1, 64)).astype(np.float32),
        action_vector=rng.uniform(-1, 1, (n, 64)).astype(np.float32),
        rewards={r: rng.random(n).astype(np.float32) for r in names},
        success=n % 2 == 0,
        meta={"items": {"log": 0, "diamond": n - 1 if n % 2 == 0 else -1}, "skill": {"slip": 0.1}},
    )


def failing_play(task, world_seed, skill_seed, obf_key=0, texture_key=0) -> Episode:
    """``fake_play``, but demonstration 2 of ObtainDiamond crashes (an interrupted run)."""
    if world_seed == demos.episode_seeds(0, "ObtainDiamond", 2)[0]:
        raise RuntimeError("interrupted")
    return fake_play(task, world_seed, skill_seed, obf_key, texture_key)


def test_layout_keys_shapes_and_metadata(tiny_dataset):
    assert sorted(os.listdir(tiny_dataset)) == sorted(ENV_DIRS + ("VERSION",))
    assert (tiny_dataset / "VERSION").read_text() == "3"  # MineRL's data version marker
    for env_dir in ENV_DIRS:
        names = sorted(n for n in os.listdir(tiny_dataset / env_dir) if n != "dataset.json")
        assert len(names) == 3 and all(n.startswith("v3_") for n in names)
        info = json.loads((tiny_dataset / env_dir / "dataset.json").read_text())
        assert info["env_id"] == "mineworld/" + env_dir[len("MineRL") :]
        assert (info["obf_key"], info["texture_key"], info["made_with"]["seed"]) == (0, 0, 0)
        for name in names:
            traj = tiny_dataset / env_dir / name
            assert sorted(os.listdir(traj)) == ["metadata.json", "rendered.npz"]
            with np.load(traj / "rendered.npz") as npz:
                assert set(npz.files) == NPZ_KEYS
                n = len(npz["reward"])
                assert (
                    npz["action$vector"].shape == (n, 64)
                    and npz["action$vector"].dtype == np.float32
                )
                assert npz["observation$vector"].shape == (n + 1, 64)
                assert (
                    npz["observation$pov"].shape == (n + 1, 64, 64, 3)
                    and npz["observation$pov"].dtype == np.uint8
                )
                reward = npz["reward"]
            meta = json.loads((traj / "metadata.json").read_text())
            assert (
                meta["stream_name"] == name
                and meta["duration_steps"] == n
                and meta["duration_ms"] == 50 * n
            )
            assert meta["total_reward"] == pytest.approx(float(reward.sum()), rel=1e-6)
            assert meta["success"] in ("True", "False")  # MineRL's type: str(bool)
            assert meta["true_video_frame_count"] == n + 1
            assert (meta["obf_key"], meta["texture_key"]) == (0, 0)
            assert meta["world_seed"] == meta["demonstrator"]["world_seed"]
            assert "skill" in meta["demonstrator"] and "items" in meta["demonstrator"]


def test_sparse_and_dense_share_trajectories_and_compressed_bytes(tiny_dataset):
    sparse, dense = (tiny_dataset / d for d in ENV_DIRS[1:])
    names = sorted(n for n in os.listdir(sparse) if n != "dataset.json")
    assert names == sorted(n for n in os.listdir(dense) if n != "dataset.json")
    differ = 0
    for name in names:
        with (
            zipfile.ZipFile(sparse / name / "rendered.npz") as a,
            zipfile.ZipFile(dense / name / "rendered.npz") as b,
        ):
            assert a.testzip() is None and b.testzip() is None  # every CRC checks out
            for key in ("observation$pov.npy", "observation$vector.npy", "action$vector.npy"):
                assert a.getinfo(key).compress_type == zipfile.ZIP_DEFLATED
                assert a.getinfo(key).CRC == b.getinfo(key).CRC and a.read(key) == b.read(key)
            differ += a.read("reward.npy") != b.read("reward.npy")
    assert differ > 0  # dense rewards pay for every increase, sparse only for firsts


@pytest.mark.parametrize("env_dir", ENV_DIRS)
def test_data_replays_exactly_in_the_env_it_records(tiny_dataset, env_dir):
    """The recorded world seed, env kwargs and actions reproduce the recorded observations and
    rewards."""
    pipe = data.make(env_dir, tiny_dataset)
    traj = pipe.load_trajectory(pipe.get_trajectory_names()[0])
    env_id = pipe.env_kwargs["env_id"]
    env = make_env(
        env_id, obf_key=pipe.env_kwargs["obf_key"], texture_key=pipe.env_kwargs["texture_key"]
    )
    obs, _ = env.reset(seed=traj.metadata["world_seed"])
    np.testing.assert_array_equal(obs["pov"], traj.pov[0])
    np.testing.assert_array_equal(obs["vector"], traj.obs_vector[0])
    for t in range(len(traj)):
        obs, reward, terminated, truncated, _ = env.step({"vector": traj.action_vector[t]})
        np.testing.assert_array_equal(obs["vector"], traj.obs_vector[t + 1])
        np.testing.assert_array_equal(obs["pov"], traj.pov[t + 1])
        assert reward == traj.reward[t], t
    env.close()


def test_interrupted_run_leaves_whole_trajectories_and_a_rerun_completes(tmp_path):
    with pytest.raises(RuntimeError, match="interrupted"):
        demos.write_dataset(
            tmp_path, treechop=2, obtain_diamond=4, workers=1, play=failing_play, **QUIET
        )
    sparse = data.make("MineRLObtainDiamondVectorObf-v0", tmp_path)
    kept = sparse.get_trajectory_names()
    treechop_missing = 2 - len(data.make(ENV_DIRS[0], tmp_path).get_trajectory_names())
    crashed = demos.trajectory_name(2, demos.episode_seeds(0, "ObtainDiamond", 2)[0])
    assert crashed not in kept and kept  # the crash lost only its own demonstration
    for name in kept:
        assert len(sparse.load_trajectory(name)) > 0
    # A write killed halfway leaves a temp dir with a partial file: never read as a trajectory.
    temp = tmp_path / ENV_DIRS[1] / f"{demos.TEMP}{crashed}-123"
    temp.mkdir()
    (temp / "rendered.npz").write_bytes(b"PK\x03\x04 half")
    assert sparse.get_trajectory_names() == kept
    # An ObtainDiamond demonstration whose dense copy was not yet renamed into place. (The pool is
    # terminated while its worker may still be writing, so the crash itself can leave such a half
    # pair too.)
    whole = sorted(set(kept) & set(data.make(ENV_DIRS[2], tmp_path).get_trajectory_names()))
    shutil.rmtree(tmp_path / ENV_DIRS[2] / whole[0])
    whole = whole[1:]
    inodes = {
        name: os.stat(tmp_path / ENV_DIRS[1] / name / "rendered.npz").st_ino for name in whole
    }

    lines = []
    demos.write_dataset(
        tmp_path, treechop=2, obtain_diamond=4, workers=1, play=fake_play, log=lines.append
    )
    assert lines[0].startswith(
        f"writing {4 - len(whole) + treechop_missing} of 2 Treechop + 4 ObtainDiamond"
    )
    assert not temp.exists()
    for env_dir in ENV_DIRS[1:]:
        assert len(data.make(env_dir, tmp_path).get_trajectory_names()) == 4
    for name, inode in inodes.items():  # complete trajectories were not rewritten
        assert os.stat(tmp_path / ENV_DIRS[1] / name / "rendered.npz").st_ino == inode
    assert not [n for d in ENV_DIRS for n in os.listdir(tmp_path / d) if n.startswith(demos.TEMP)]


def test_resuming_with_other_settings_is_refused(tmp_path):
    demos.write_dataset(tmp_path, treechop=1, obtain_diamond=1, workers=1, play=fake_play, **QUIET)
    with pytest.raises(data.DatasetError, match=r"dataset\.json.*obf_key"):
        demos.write_dataset(
            tmp_path, treechop=1, obtain_diamond=1, obf_key=1, workers=1, play=fake_play, **QUIET
        )


def test_more_demonstrations_extend_without_changing_existing_ones(tmp_path):
    demos.write_dataset(tmp_path, treechop=1, obtain_diamond=2, workers=1, play=fake_play, **QUIET)
    first = data.make(ENV_DIRS[1], tmp_path).get_trajectory_names()
    demos.write_dataset(tmp_path, treechop=1, obtain_diamond=3, workers=1, play=fake_play, **QUIET)
    assert data.make(ENV_DIRS[1], tmp_path).get_trajectory_names()[:2] == first


def test_summary_rates_from_metadata(tmp_path):
    summary = demos.write_dataset(
        tmp_path, treechop=2, obtain_diamond=5, workers=2, play=fake_play, **QUIET
    )
    episodes = [
        fake_play("ObtainDiamond", *demos.episode_seeds(0, "ObtainDiamond", i)) for i in range(5)
    ]
    od = summary["tasks"]["ObtainDiamond"]
    assert od["demonstrations"] == 5
    assert od["success_rate"] == pytest.approx(np.mean([e.success for e in episodes]))
    assert od["median_steps"] == np.median([len(e.action_vector) for e in episodes])
    assert od["item_rates"] == {
        "log": 1.0,
        "diamond": pytest.approx(np.mean([e.success for e in episodes])),
    }
    assert summary["disk_bytes"] > 0 and summary["wall_seconds"] > 0
    text = demos.format_summary(summary)
    assert "ObtainDiamond: 5 demonstrations" in text and "wall time" in text and "disk" in text


def test_cli_writes_with_the_real_demonstrator(tmp_path, capsys):
    demos.main(
        [
            "--out",
            str(tmp_path),
            "--treechop",
            "1",
            "--obtain-diamond",
            "1",
            "--seed",
            "7",
            "--obf-key",
            "3",
            "--texture-key",
            "2",
            "--workers",
            "1",
        ]
    )
    printed = capsys.readouterr().out
    assert (
        "[2/2]" in printed
        and "success" in printed
        and "median length" in printed
        and "wall time" in printed
    )
    pipe = data.make("mineworld/TreechopVectorObf-v0", tmp_path)
    assert pipe.env_kwargs == {
        "env_id": "mineworld/TreechopVectorObf-v0",
        "obf_key": 3,
        "texture_key": 2,
    }
    meta = pipe.load_trajectory(pipe.get_trajectory_names()[0]).metadata
    assert (meta["obf_key"], meta["texture_key"]) == (3, 2)
    assert (meta["world_seed"], meta["skill_seed"]) == demos.episode_seeds(7, "Treechop", 0)


def test_raw_datasets_replay_through_load_data_with_item_names(every_dataset):
    """The raw datasets hold the demonstrator's own actions (enums as item names) and the raw state:
    fed back to the raw env as they come out of load_data, they reproduce its observations and
    rewards."""
    for env_dir in (
        "MineRLObtainDiamond-v0",
        "MineRLTreechop-v0",
        "MineRLObtainIronPickaxeDense-v0",
    ):
        pipe = data.make(env_dir, every_dataset)
        name = pipe.get_trajectory_names()[-1]
        steps = list(pipe.load_data(name, include_metadata=True))
        env = make_env(pipe.env_kwargs["env_id"], texture_key=pipe.env_kwargs["texture_key"])
        obs, _ = env.reset(seed=steps[0][5]["world_seed"])
        for t, (state, action, reward, _next_state, _done, _) in enumerate(steps):
            for item in ("log", "planks", "iron_pickaxe"):
                assert obs["inventory"][item] == state["inventory"][item], (env_dir, t, item)
            assert (
                T.MAINHAND[obs["equipped_items"]["mainhand"]["type"]]
                == state["equipped_items.mainhand.type"]
            )
            assert (
                obs["equipped_items"]["mainhand"]["damage"]
                == state["equipped_items.mainhand.damage"]
            )
            np.testing.assert_array_equal(obs["pov"], state["pov"])
            obs, env_reward, terminated, truncated, _ = env.step(action)
            assert env_reward == reward, (env_dir, t)
        assert terminated == (steps[-1][5]["success"] == "True") or truncated


def test_raw_and_vector_obf_datasets_hold_the_same_trajectories(every_dataset):
    raw, obf = (
        data.make("MineRLObtainDiamond-v0", every_dataset),
        data.make(ENV_DIRS[1], every_dataset),
    )
    assert raw.get_trajectory_names() == obf.get_trajectory_names()
    name = raw.get_trajectory_names()[0]
    decode = make_env(
        obf.env_kwargs["env_id"], obf_key=obf.env_kwargs["obf_key"]
    ).unwrapped.core.obfuscator
    traj = obf.load_trajectory(name)
    inventory = decode.decode_state(traj.obs_vector)["inventory"]  # a test may decode
    states = [s[0] for s in raw.load_data(name)]
    for i, item in enumerate(T.INVENTORY_ITEMS):
        np.testing.assert_array_equal([s["inventory"][item] for s in states], inventory[:-1, i])
    np.testing.assert_array_equal(np.stack([s["pov"] for s in states]), traj.pov[:-1])


def test_iron_pickaxe_datasets_end_on_the_iron_pickaxe(every_dataset):
    diamond = data.make(ENV_DIRS[1], every_dataset)
    for env_dir in (
        "MineRLObtainIronPickaxeVectorObf-v0",
        "MineRLObtainIronPickaxeDenseVectorObf-v0",
    ):
        pipe = data.make(env_dir, every_dataset)
        assert pipe.get_trajectory_names() == diamond.get_trajectory_names()
        for name in pipe.get_trajectory_names():
            cut, whole = pipe.load_trajectory(name), diamond.load_trajectory(name)
            made = whole.metadata["demonstrator"]["items"]["iron_pickaxe"]
            assert len(cut) == (made + 1 if made >= 0 else len(whole))
            assert cut.metadata["success"] == str(made >= 0)
            np.testing.assert_array_equal(cut.obs_vector, whole.obs_vector[: len(cut) + 1])
            if "Dense" not in env_dir:
                np.testing.assert_array_equal(cut.reward, whole.reward[: len(cut)])
        # The IronPickaxe env ends exactly where its data does.
        traj = pipe.load_trajectory(name)
        env = make_env(
            pipe.env_kwargs["env_id"],
            obf_key=pipe.env_kwargs["obf_key"],
            texture_key=pipe.env_kwargs["texture_key"],
        )
        env.reset(seed=traj.metadata["world_seed"])
        ends = [any(env.step({"vector": a})[2:4]) for a in traj.action_vector]
        assert ends[-1] == (traj.metadata["success"] == "True") and not any(ends[:-1])


def test_old_layout_roots_are_read_but_not_extended(tmp_path):
    old = tmp_path / ENV_DIRS[0] / "0000-world1"
    demos.write_dataset(
        tmp_path,
        treechop=1,
        obtain_diamond=0,
        workers=1,
        play=fake_play,
        datasets=[ENV_DIRS[0]],
        **QUIET,
    )
    (name,) = data.make(ENV_DIRS[0], tmp_path).get_trajectory_names()
    os.rename(tmp_path / ENV_DIRS[0] / name, old)  # what mineworld wrote before the v3 layout
    os.remove(tmp_path / "VERSION")
    assert data.make(ENV_DIRS[0], tmp_path).get_trajectory_names() == ["0000-world1"]
    with pytest.raises(
        data.DatasetError, match=f"{tmp_path / ENV_DIRS[0]}: data of mineworld's earlier layout"
    ):
        demos.write_dataset(
            tmp_path, treechop=2, obtain_diamond=0, workers=1, play=fake_play, **QUIET
        )
    with pytest.raises(ValueError, match="unknown dataset 'MineRLNavigate-v0'"):
        demos.write_dataset(
            tmp_path / "new", treechop=1, obtain_diamond=0, datasets=["MineRLNavigate-v0"], **QUIET
        )
    with pytest.raises(ValueError, match="no raw_actions"):
        demos.write_dataset(
            tmp_path / "raw",
            treechop=1,
            obtain_diamond=0,
            workers=1,
            play=fake_play,
            datasets=["MineRLTreechop-v0"],
            **QUIET,
        )


def test_resuming_rewrites_damaged_trajectories_byte_for_byte(tmp_path):
    demos.write_dataset(tmp_path, treechop=1, obtain_diamond=4, workers=1, play=fake_play, **QUIET)
    env_dir = tmp_path / ENV_DIRS[1]
    names = data.make(ENV_DIRS[1], tmp_path).get_trajectory_names()[:4]
    originals = {n: (env_dir / n / "rendered.npz").read_bytes() for n in names}
    (env_dir / names[0] / "rendered.npz").write_bytes(originals[names[0]][:-50])  # truncated
    flipped = bytearray(originals[names[1]])
    flipped[len(flipped) // 2] ^= 1
    (env_dir / names[1] / "rendered.npz").write_bytes(bytes(flipped))  # a flipped bit, same size
    os.remove(env_dir / names[2] / "metadata.json")  # killed between the two files, by hand
    untouched = os.stat(env_dir / names[3] / "rendered.npz").st_ino

    lines = []
    demos.write_dataset(
        tmp_path, treechop=1, obtain_diamond=4, workers=1, play=fake_play, log=lines.append
    )
    assert [line.split(":")[0] for line in lines[:3]] == [str(env_dir / n) for n in names[:3]]
    assert all("damaged or incomplete" in line for line in lines[:3]) and "writing 3 of" in lines[3]
    for name in names:
        assert (env_dir / name / "rendered.npz").read_bytes() == originals[name]
    assert os.stat(env_dir / names[3] / "rendered.npz").st_ino == untouched  # whole ones are kept
    pipe = data.make(ENV_DIRS[1], tmp_path)
    assert [len(pipe.load_trajectory(n)) for n in names] == [
        len(pipe.load_trajectory(n, False)) for n in names
    ]


def test_trajectories_written_before_checksums_count_if_their_zip_checks(tmp_path):
    demos.write_dataset(tmp_path, treechop=1, obtain_diamond=2, workers=1, play=fake_play, **QUIET)
    env_dir = tmp_path / ENV_DIRS[1]
    legacy = data.make(ENV_DIRS[1], tmp_path).get_trajectory_names()[:2]
    for name in legacy:  # trajectories whose metadata records no checksums
        meta = json.loads((env_dir / name / "metadata.json").read_text())
        del meta[data.NPZ_SHA256_KEY], meta[data.NPZ_BYTES_KEY]
        (env_dir / name / "metadata.json").write_text(json.dumps(meta))
    with zipfile.ZipFile(env_dir / legacy[1] / "rendered.npz") as archive:
        info = archive.getinfo("reward.npy")
    blob = bytearray((env_dir / legacy[1] / "rendered.npz").read_bytes())
    # inside the reward's deflated bytes
    blob[info.header_offset + 30 + len(info.filename) + 2] ^= 0xFF
    (env_dir / legacy[1] / "rendered.npz").write_bytes(bytes(blob))
    kept = os.stat(env_dir / legacy[0] / "rendered.npz").st_ino
    lines = []
    demos.write_dataset(
        tmp_path, treechop=1, obtain_diamond=2, workers=1, play=fake_play, log=lines.append
    )
    assert lines[0].startswith(f"{env_dir / legacy[1]}: damaged") and "writing 1 of" in lines[1]
    assert os.stat(env_dir / legacy[0] / "rendered.npz").st_ino == kept


def test_a_second_writer_is_refused_while_the_first_holds_the_lock(tmp_path):
    with demos.dataset_lock(str(tmp_path)):
        assert (tmp_path / demos.LOCK_FILE).read_text() == f"{os.getpid()}\n"
        with pytest.raises(
            data.DatasetError, match=rf"another writer \(pid {os.getpid()}\) is writing"
        ):
            demos.write_dataset(
                tmp_path, treechop=1, obtain_diamond=1, workers=1, play=fake_play, **QUIET
            )
    assert not (tmp_path / demos.LOCK_FILE).exists()
    # left by a killed writer: no process holds it
    (tmp_path / demos.LOCK_FILE).write_text("999999999\n")
    demos.write_dataset(tmp_path, treechop=1, obtain_diamond=1, workers=1, play=fake_play, **QUIET)
    # and the lock file is gone again
    assert sorted(os.listdir(tmp_path)) == sorted(ENV_DIRS + ("VERSION",))


def test_negative_counts_and_a_full_disk_are_errors_naming_what(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="must be >= 0"):
        demos.write_dataset(
            tmp_path, treechop=-1, obtain_diamond=1, workers=1, play=fake_play, **QUIET
        )

    def full(path, members):
        with open(path, "wb") as f:
            f.write(b"PK")
            raise OSError(28, "No space left on device")  # what write() raises: no file name

    monkeypatch.setattr(demos, "_write_npz", full)
    with pytest.raises(OSError, match="No space left") as error:
        demos.write_dataset(
            tmp_path, treechop=0, obtain_diamond=1, workers=1, play=fake_play, **QUIET
        )
    assert error.value.filename.startswith(str(tmp_path / ENV_DIRS[1]))
