"""Third-party MineRL and gymnasium code, as it calls the API, run against mineworld with
``import minerl`` mapped to mineworld (the shim of docs/compatibility.md) and nothing else changed.
Each test is written from what that code calls: minerl 0.3.7's docs tutorials (data sampling,
k-means over VectorObf actions), the PFRL-based 2020 baselines' data loading (k-means caches,
SQIL's trajectory walker and reward boundaries, DQfD's buffer filling, the data check every
submission ran) and gymnasium's own vector-env idioms. Also real MineRL data's exact layout
(rendered.npz without the pov + recording.mp4 + metadata.json, no dataset.json), built here."""

from __future__ import annotations

import json
import os
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from sklearn.cluster import KMeans

import mineworld
from mineworld import data, demos
from mineworld import items as T


@pytest.fixture
def minerl(monkeypatch, every_dataset):
    """``import minerl`` gives mineworld (the three-line shim of docs/compatibility.md), with
    MINERL_DATA_ROOT set as the tutorials expect."""
    monkeypatch.setitem(sys.modules, "minerl", mineworld)
    monkeypatch.setitem(sys.modules, "minerl.data", mineworld.data)
    monkeypatch.setenv("MINERL_DATA_ROOT", str(every_dataset))
    import minerl
    import minerl.data  # noqa: F401 - as third-party code imports it

    return minerl


# ---------------------------------------------------------- minerl's docs tutorials
def test_data_sampling_tutorial_on_the_raw_obtain_diamond_data(minerl):
    dataset = minerl.data.make("MineRLObtainDiamond-v0")
    seen = 0
    for current_state, action, reward, next_state, done in dataset.batch_iter(
        batch_size=1, num_epochs=1, seq_len=32
    ):
        assert current_state["pov"][0].shape == (32, 64, 64, 3)
        assert reward.shape == (1, 32) and done.dtype == bool and np.isfinite(reward[-1]).all()
        assert set(current_state["inventory"]) == set(T.INVENTORY_ITEMS)
        # item names
        assert action["craft"].shape == (1, 32) and set(action["craft"].ravel()) <= set(T.CRAFT)
        within = ~done[0, :-1]  # a new trajectory follows a done
        np.testing.assert_array_equal(
            next_state["pov"][0, :-1][within], current_state["pov"][0, 1:][within]
        )
        seen += 1
    assert seen > 0


def test_kmeans_tutorial_on_treechop_vector_obf(minerl):
    dat = minerl.data.make("MineRLTreechopVectorObf-v0")
    act_vectors = []
    for _, act, _, _, _ in dat.batch_iter(16, 32, 2, preload_buffer_size=20):
        act_vectors.append(act["vector"])
        if len(act_vectors) > 1000:
            break
    acts = np.concatenate(act_vectors).reshape(-1, 64)
    assert len(act_vectors) > 1 and acts.shape[0] == 16 * 32 * len(act_vectors)
    kmeans = KMeans(n_clusters=30, random_state=0, n_init=1).fit(acts[:100000])
    # The tutorial then acts with the centres; in gymnasium's API (5-tuple step, reset -> (obs,
    # info)).
    env = gymnasium.make("mineworld/TreechopVectorObf-v0")
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    net_reward, terminated, truncated = 0.0, False, False
    for i in range(40):
        if i % 4 == 0:
            action = {"vector": kmeans.cluster_centers_[rng.choice(30)].astype(np.float32)}
        obs, reward, terminated, truncated, info = env.step(action)
        net_reward += reward
    assert env.observation_space.contains(obs) and net_reward >= 0


def test_first_agent_tutorial_noop_then_keys(minerl):
    env = gymnasium.make("mineworld/ObtainDiamond-v0")
    obs, _ = env.reset(seed=3)
    action = env.action_space.noop()
    action["camera"] = [0, 0.03 * 10.0]
    action["back"], action["forward"], action["jump"], action["attack"] = 0, 1, 1, 1
    obs, reward, terminated, truncated, info = env.step(action)
    assert env.observation_space.contains(obs) and reward == 0.0


# ---------------------------------------------------------- the PFRL-based 2020 baselines
@pytest.mark.parametrize(
    "env_id", ["MineRLTreechopVectorObf-v0", "MineRLObtainDiamondVectorObf-v0"]
)
def test_baselines_cached_kmeans_one_epoch(minerl, env_id):
    dat = minerl.data.make(env_id)
    act_vectors = []
    for _, act, _, _, _ in dat.batch_iter(
        batch_size=2, seq_len=32, num_epochs=1, preload_buffer_size=32, seed=0
    ):
        act_vectors.append(act["vector"])
    acts = np.concatenate(act_vectors).reshape(-1, 64)
    kmeans = KMeans(n_clusters=8, random_state=0, n_init=1).fit(acts)
    assert kmeans.cluster_centers_.shape == (8, 64)


def test_sqil_walks_trajectories_with_next_until_done(minerl):
    dat = minerl.data.make("MineRLObtainDiamondVectorObf-v0", num_workers=1)
    moved, chopped, boundaries = [], [], []
    for episode_name in dat.get_trajectory_names():
        traj = dat.load_data(episode_name)
        dn, current_reward_sum = False, 0
        while not dn:
            ob, act, rw, next_ob, dn = next(traj)
            current_reward_sum += rw
            boundaries.append(current_reward_sum)
            (chopped if np.allclose(ob["vector"], next_ob["vector"]) else moved).append(
                act["vector"]
            )
    assert moved and chopped  # the vector changes on some steps only (crafts, mining)
    assert sorted(boundaries)[-1] == max(boundaries) > 0
    # The SQIL data wrapper draws episodes by name.
    name = np.random.default_rng(0).choice(dat.get_trajectory_names())
    ob, ac, rw, nob, dn = next(dat.load_data(str(name)))
    assert ob["pov"].shape == (64, 64, 3) and ac["vector"].shape == (64,) and not dn


def test_dqfd_fills_its_buffer_with_metadata(minerl):
    dat = minerl.data.make("MineRLObtainDiamondVectorObf-v0")
    acts = np.concatenate(
        [act["vector"] for _, act, _, _, _ in dat.batch_iter(1, 32, 2, preload_buffer_size=20)]
    )
    kmeans = KMeans(n_clusters=4, random_state=0, n_init=1).fit(acts.reshape(-1, 64))
    trajectories = dat.get_trajectory_names()
    for trajectory in trajectories[:2]:
        first, frames, actions = True, [], []
        for state, a, _r, next_state, _done, meta in dat.load_data(
            trajectory, include_metadata=True
        ):
            if first:
                first = False
                assert meta["stream_name"] == trajectory
                assert meta["success"] in ("True", "False") and meta["duration_steps"] > 0
                assert isinstance(meta["total_reward"], float)
                frames.append(np.moveaxis(state["pov"], -1, 0))
            frames.append(np.moveaxis(next_state["pov"], -1, 0))
            actions.append(kmeans.predict(a["vector"].reshape(1, -1))[0])
        assert len(frames) == meta["duration_steps"] + 1 == len(actions) + 1


def test_submission_data_check_and_download(minerl, tmp_path):
    reasons = []

    def verify(data_dir: str) -> None:
        """What every 2020 submission's utility/verify_or_download_data.py does."""
        should_download = True
        try:
            dataset = minerl.data.make("MineRLObtainDiamondVectorObf-v0", data_dir=data_dir)
            assert len(dataset._get_all_valid_recordings(dataset.data_dir)) > 0
            should_download = False
        except FileNotFoundError:
            reasons.append("missing")
        except RuntimeError:
            reasons.append("out of date")
        except AssertionError:
            reasons.append("empty")
        if should_download:
            minerl.data.download(data_dir)

    verify(os.environ["MINERL_DATA_ROOT"])
    assert reasons == []
    with pytest.raises(data.DatasetError, match=r"python -m mineworld.demos --out .*nowhere"):
        verify(str(tmp_path / "nowhere"))  # download says why there is nothing to download
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "VERSION").write_text("2")
    with pytest.raises(data.DatasetError, match="mineworld.demos"):
        verify(str(tmp_path / "old"))
    (tmp_path / "other").mkdir()
    with pytest.raises(data.DatasetError, match="mineworld.demos"):
        verify(str(tmp_path / "other"))  # a data root without this dataset
    assert reasons == ["missing", "out of date", "missing"]
    with pytest.raises(data.DatasetError, match="nothing|not downloaded"):
        minerl.data.make(
            "MineRLTreechopVectorObf-v0", data_dir=str(tmp_path / "nowhere"), force_download=True
        )


# ---------------------------------------------------------- minerl 0.3.7's signatures and semantics
def test_make_and_batch_iter_take_minerl_positional_order(minerl, every_dataset):
    pipe = minerl.data.make("MineRLTreechopVectorObf-v0", str(every_dataset), 2, 16, 8, False)
    assert (pipe.number_of_workers, pipe.worker_batch_size, pipe.size_to_dequeue) == (2, 16, 8)
    assert pipe.data_dir == str(every_dataset / "MineRLTreechopVectorObf-v0")
    assert pipe.environment == "MineRLTreechopVectorObf-v0"
    # batch_iter(batch_size, seq_len, num_epochs, preload_buffer_size, seed, include_metadata): the
    # fourth is the buffer size, not the seed, so two calls with seed=5 agree whatever the buffer
    # size.
    one = [b[1]["vector"] for b in pipe.batch_iter(4, 64, 1, 20, 5)]
    again = [b[1]["vector"] for b in pipe.batch_iter(4, 64, 1, 2, 5)]
    assert len(one) == len(again) > 0 and all(np.array_equal(a, b) for a, b in zip(one, again))
    # num_epochs=-1 (the default) and 0 loop forever, as minerl's.
    for epochs in (-1, 0):
        forever = pipe.batch_iter(4, 64, epochs, 2, 5)
        assert sum(1 for _, _ in zip(range(3 * len(one)), forever)) == 3 * len(one)
    with pytest.warns(UserWarning, match="no metadata"):
        batch = next(pipe.batch_iter(4, 64, 1, 2, 5, True))
    assert len(batch) == 5  # minerl yields no metadata from batch_iter either
    with pytest.raises(ValueError, match="preload_buffer_size=0"):
        next(pipe.batch_iter(4, 64, 1, 0))
    with pytest.raises(ValueError, match="num_workers=0"):
        minerl.data.make("MineRLTreechopVectorObf-v0", str(every_dataset), 0)


def test_pipeline_spec_spaces_paths_and_deprecated_iterators(minerl, every_dataset):
    pipe = minerl.data.make("MineRLObtainDiamondVectorObf-v0")
    assert (
        pipe.spec.id == "mineworld/ObtainDiamondVectorObf-v0"
        and pipe.spec.max_episode_steps == 6000
    )
    obs, act, *_ = next(pipe.load_data(pipe.get_trajectory_names()[0]))
    assert pipe.observation_space.contains(obs) and pipe.action_space.contains(act)
    assert pipe.action_space.noop()["vector"].shape == (64,)
    raw = minerl.data.make("MineRLObtainDiamond-v0")
    assert set(raw.action_space.spaces) == set(T.KEYS) | {"camera"} | set(T.ENUMS)
    # _get_all_valid_recordings gives paths, and load_data takes a path as minerl's does.
    recordings = pipe._get_all_valid_recordings(pipe.data_dir)
    assert [os.path.basename(p) for p in recordings] == pipe.get_trajectory_names()
    assert len(list(pipe.load_data(recordings[0]))) == len(
        list(pipe.load_data(pipe.get_trajectory_names()[0]))
    )
    for deprecated in (pipe.sarsd_iter, pipe.seq_iter):
        with pytest.raises(DeprecationWarning, match="batch_iter"):
            deprecated()
    with pytest.raises(data.DatasetError, match="a raw dataset has no vectors"):
        raw.load_trajectory(raw.get_trajectory_names()[0])


def test_import_mineworld_exposes_data():
    import mineworld as minerl

    assert minerl.data.make is data.make and minerl.data.DataPipeline is data.DataPipeline


def test_data_version_and_layout_checks(every_dataset, tmp_path):
    assert (every_dataset / "VERSION").read_text() == "3"
    assert all(
        n.startswith("v3_")
        for n in data.make("MineRLTreechop-v0", every_dataset).get_trajectory_names()
    )
    (tmp_path / "VERSION").write_text("4")
    (tmp_path / "MineRLTreechop-v0").mkdir()
    with pytest.raises(
        data.DatasetVersionError, match=rf"{tmp_path / 'VERSION'}: data version '4'"
    ):
        data.make("MineRLTreechop-v0", tmp_path)
    assert issubclass(data.DatasetVersionError, RuntimeError) and issubclass(
        data.DatasetNotFoundError, FileNotFoundError
    )


# ---------------------------------------------------------- real MineRL data, its exact layout
LOADING = 3  # leading frames of the client loading, as real recordings have


def test_real_minerl_raw_layout_with_an_mp4(tmp_path):
    """A trajectory as MineRL publishes it: VERSION, a v3_ name, rendered.npz with v3's raw keys and
    no pov, recording.mp4 with loading frames first, metadata.json with str success, no
    dataset.json."""
    pytest.importorskip(
        "cv2", reason="the optional video extra (requirements-minerl.txt) is not installed"
    )
    n = 12
    (tmp_path / "VERSION").write_text("3")
    directory = tmp_path / "MineRLObtainDiamond-v0" / "v3_fixture_stream-1_0-12"
    directory.mkdir(parents=True)
    crafts = np.array(["none", "planks", "stick"] * 4)
    arrays = {
        "reward": np.arange(n, dtype=np.float32),
        "action$camera": np.zeros((n, 2), np.float32),
        "action$craft": crafts,
        "observation$inventory$log": np.arange(n + 1),
        "observation$equipped_items.mainhand.type": np.array(["none"] * (n + 1)),
    }
    arrays.update({f"action${k}": np.ones(n, np.int64) * (k == "forward") for k in T.KEYS})
    np.savez_compressed(directory / "rendered.npz", **arrays)
    frames = np.zeros((LOADING + n + 1, 64, 64, 3), np.uint8)
    frames[:, :, :, 0] = 15 * np.arange(LOADING + n + 1)[:, None, None]  # frame i is red 15 i
    demos.write_video(str(directory / "recording.mp4"), frames)
    (directory / "metadata.json").write_text(
        json.dumps(
            {
                "success": "True",
                "duration_ms": 50 * n,
                "duration_steps": n,
                "total_reward": float(arrays["reward"].sum()),
                "stream_name": directory.name,
                "true_video_frame_count": LOADING + n + 1,
            }
        )
    )

    pipe = data.make("MineRLObtainDiamond-v0", tmp_path)
    assert pipe.get_trajectory_names() == [directory.name] and pipe.env_kwargs == {
        "env_id": "MineRLObtainDiamond-v0"
    }
    steps = list(pipe.load_data(directory.name, include_metadata=True))
    assert len(steps) == n
    for t, (obs, act, reward, next_obs, done, meta) in enumerate(steps):
        # state t is frame LOADING + t
        assert abs(float(obs["pov"][..., 0].mean()) - 15 * (LOADING + t)) < 6
        assert obs["inventory"]["log"] == t and next_obs["inventory"]["log"] == t + 1
        # v3's flat key, as minerl 0.3.7 yields it
        assert obs["equipped_items.mainhand.type"] == "none"
        assert (
            act["craft"] == crafts[t]
            and act["forward"] == 1
            and reward == t
            and done == (t == n - 1)
        )
        assert meta["success"] == "True"
    # minerl's alignment repeats the frame before the final state's.
    np.testing.assert_array_equal(steps[-1][3]["pov"], steps[-1][0]["pov"])
    ((obs, act, reward, _, done),) = list(pipe.batch_iter(1, n, 1))
    assert (
        obs["pov"].shape == (1, n, 64, 64, 3)
        and list(act["craft"][0]) == list(crafts)
        and done[0, -1]
    )


def test_written_mp4_is_read_like_real_minerl_data(tmp_path):
    """--video's recording.mp4 holds the npz pov's frames; with the pov taken out of the npz and
    dataset.json gone (MineRL's own layout), the reader takes the pov from the mp4 with minerl's
    alignment instead."""
    pytest.importorskip(
        "cv2", reason="the optional video extra (requirements-minerl.txt) is not installed"
    )
    datasets = ["MineRLObtainDiamondVectorObf-v0", "MineRLObtainIronPickaxe-v0"]
    demos.write_dataset(
        tmp_path / "root",
        treechop=0,
        obtain_diamond=1,
        workers=1,
        datasets=datasets,
        video=True,
        log=lambda line: None,
    )
    for dataset in datasets:
        env_dir = tmp_path / "root" / dataset
        (name,) = data.make(dataset, tmp_path / "root").get_trajectory_names()
        meta = json.loads((env_dir / name / "metadata.json").read_text())
        frames = data.read_video(str(env_dir / name / "recording.mp4"))
        with np.load(env_dir / name / "rendered.npz") as npz:
            arrays = dict(npz)
        pov = arrays.pop("observation$pov")
        assert len(frames) == meta["true_video_frame_count"] == len(pov)
        # lossy codec, the same frames in the same order
        assert np.abs(frames.astype(int) - pov).mean() < 12
        np.savez_compressed(env_dir / name / "rendered.npz", **arrays)
        os.remove(env_dir / "dataset.json")
        # mineworld's own checks: MineRL records neither
        for key in (data.NPZ_SHA256_KEY, data.NPZ_BYTES_KEY):
            del meta[key]
        (env_dir / name / "metadata.json").write_text(json.dumps(meta))
        steps = list(data.make(dataset, tmp_path / "root").load_data(name))
        from_video = np.stack([s[0]["pov"] for s in steps] + [steps[-1][3]["pov"]])
        want = pov.copy()
        want[-1] = want[-2]  # minerl's alignment repeats the frame before the final state's
        assert np.abs(from_video.astype(int) - want).mean() < 12


# ---------------------------------------------------------- gymnasium's vector-env idioms
def _sync(env_id: str, n: int) -> SyncVectorEnv:
    return SyncVectorEnv(
        [lambda: gymnasium.make(env_id, max_episode_steps=7)] * n,
        autoreset_mode=AutoresetMode.SAME_STEP,
    )


@pytest.mark.parametrize(
    "env_id", ["mineworld/ObtainDiamondVectorObf-v0", "mineworld/ObtainDiamond-v0"]
)
def test_native_vector_env_matches_sync_vector_env_final_obs_and_list_seeds(env_id):
    n = 3
    native = gymnasium.make_vec(env_id, num_envs=n, max_episode_steps=7, autoreset_mode="SameStep")
    sync = _sync(env_id, n)
    seeds = [5, 40, 7]
    obs, infos = native.reset(seed=seeds)
    sobs, _ = sync.reset(seed=seeds)
    np.testing.assert_array_equal(obs["pov"], sobs["pov"])
    native.action_space.seed(0)
    for _t in range(16):
        actions = native.action_space.sample()
        obs, rewards, terminations, truncations, infos = native.step(actions)
        sobs, srew, sterm, strunc, sinfos = sync.step(actions)
        np.testing.assert_array_equal(rewards, srew)
        np.testing.assert_array_equal(terminations | truncations, sterm | strunc)
        for i in range(n):
            if terminations[i] or truncations[i]:
                final = infos["final_obs"][i]  # gymnasium's idiom: one env's last observation
                assert native.single_observation_space.contains(final)
                np.testing.assert_array_equal(final["pov"], sinfos["final_obs"][i]["pov"])
            elif "final_obs" in infos:
                assert infos["final_obs"][i] is None
        np.testing.assert_array_equal(obs["pov"], sobs["pov"])
    # reset(seed=s) seeds env i with s + i: the same as the list [s, s + 1, ...].
    a, _ = native.reset(seed=9)
    b, _ = native.reset(seed=[9, 10, 11])
    np.testing.assert_array_equal(a["pov"], b["pov"])
    with pytest.raises(ValueError, match="one seed per env: 2 seeds for num_envs=3"):
        native.reset(seed=[1, 2])


def test_spec_max_episode_steps_and_noop():
    env = gymnasium.make("mineworld/TreechopVectorObf-v0")
    assert env.spec.max_episode_steps == 2000
    envs = gymnasium.make_vec("mineworld/ObtainIronPickaxe-v0", num_envs=2)
    assert envs.spec.max_episode_steps == 6000
    noop = envs.single_action_space.noop()
    assert (
        envs.single_action_space.contains(noop)
        and noop["craft"] == 0
        and noop["camera"].tolist() == [0, 0]
    )
    batched = envs.single_action_space.noop((2,))
    assert envs.action_space.contains(batched) and envs.single_action_space.no_op()["forward"] == 0
    envs.reset(seed=0)
    _, reward, *_ = envs.step(batched)
    assert (reward == 0).all()


def test_raw_env_takes_minerl_item_names():
    by_name, by_index = (gymnasium.make("mineworld/ObtainDiamond-v0") for _ in range(2))
    by_name.reset(seed=1, options={"inventory": {"log": 2}})
    by_index.reset(seed=1, options={"inventory": {"log": 2}})
    action = by_name.action_space.noop()
    named = {**action, "craft": "planks"}
    indexed = {**action, "craft": T.CRAFT.index("planks")}
    obs_a, reward_a, *_ = by_name.step(named)
    obs_b, reward_b, *_ = by_index.step(indexed)
    assert (
        reward_a == reward_b == 2.0
        and obs_a["inventory"]["planks"] == obs_b["inventory"]["planks"] == 4
    )
    vec = gymnasium.make_vec("mineworld/ObtainDiamond-v0", num_envs=2)
    vec.reset(seed=0)
    vec.step({**vec.single_action_space.noop((2,)), "equip": np.array(["air", "none"])})
    with pytest.raises(ValueError, match=r"action\['craft'\] = 'plank' is not one of"):
        by_name.step({**action, "craft": "plank"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        by_name.step({**action, "place": "dirt", "nearbySmelt": np.str_("coal")})


def test_unsupported_minerl_id_names_what_exists():
    with pytest.raises(ModuleNotFoundError, match="no counterpart"):
        mineworld.make_env("MineRLNavigate-v0")
    with pytest.raises(
        ModuleNotFoundError, match="mineworld/ObtainIronPickaxeVectorObf-v0 instead"
    ):
        mineworld.make_env("MineRLObtainIronPickaxeVectorObf-v0")


def _tree_paths(tree, prefix=()):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _tree_paths(value, prefix + (key,))
        else:
            yield prefix + (key,)


def test_every_dataset_name_reads(every_dataset):
    for name in demos.ALL_DATASETS:
        pipe = data.make(name, every_dataset)
        obs, act, reward, next_obs, done = next(pipe.load_data(pipe.get_trajectory_names()[0]))
        assert ("pov",) in set(_tree_paths(obs)) and Path(pipe.data_dir).name == name
