"""The gymnasium surface: registration, check_env, the native vector env against single envs,
autoreset with RecordEpisodeStatistics, reset options, seeding and fuzzing."""

from __future__ import annotations

import re
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import vector as vector_wrappers
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import mineworld
from mineworld import bench, calibrate, pictures
from mineworld import items as T
from mineworld.envs import MineEnv, MineVectorEnv
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW
from mineworld.rules import RawActions

OBF = "mineworld/ObtainDiamondVectorObf-v0"
RAW = "mineworld/ObtainDiamond-v0"


def test_all_ids_registered_with_both_entry_points():
    assert set(mineworld.ENV_IDS) == {
        f"mineworld/{t}{s}-v0"
        for t in (
            "Treechop",
            "ObtainDiamond",
            "ObtainDiamondDense",
            "ObtainIronPickaxe",
            "ObtainIronPickaxeDense",
        )
        for s in ("", "VectorObf")
    }
    for env_id in mineworld.ENV_IDS:
        spec = gymnasium.spec(env_id)
        assert spec.entry_point == "mineworld.envs:MineEnv"
        assert spec.vector_entry_point == "mineworld.envs:MineVectorEnv"
        assert spec.max_episode_steps == (2000 if "Treechop" in env_id else 6000)


@pytest.mark.parametrize("env_id", sorted(mineworld.ENV_IDS))
def test_check_env(env_id):
    env = gymnasium.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # MineRL's camera Box(-180, 180) and VectorObf's 1.05 bound are the spec; nothing else may be
    # flagged.
    assert [
        str(w.message) for w in caught if "symmetric and normalized" not in str(w.message)
    ] == []


@pytest.mark.parametrize("env_id", [OBF, "mineworld/TreechopVectorObf-v0"])
def test_make_vec_is_the_native_batched_env(env_id):
    envs = gymnasium.make_vec(env_id, num_envs=64)
    assert isinstance(envs.unwrapped, MineVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = envs.reset(seed=0)
    assert obs["pov"].shape == (64, 64, 64, 3) and obs["vector"].shape == (64, 64)
    assert envs.observation_space.contains(obs)
    assert envs.single_action_space["vector"].shape == (64,)
    assert float(envs.single_action_space["vector"].high[0]) == pytest.approx(1.05)
    assert float(envs.single_observation_space["vector"].high[0]) == pytest.approx(1.2)
    obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (64,)
    assert envs.observation_space.contains(obs)
    # 64 different worlds
    assert len({tiles.tobytes() for tiles in envs.unwrapped.core.world.tiles}) == 64


def _assert_tree_equal(a, b, where: str) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_tree_equal(a[k], b[k], f"{where}.{k}")
    else:
        assert np.array_equal(np.asarray(a), np.asarray(b)), where


def _row(tree, i: int):
    return (
        {k: _row(v, i) for k, v in tree.items()} if isinstance(tree, dict) else np.asarray(tree)[i]
    )


@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize("env_id", [OBF, RAW])
def test_vector_env_agrees_with_sync_vector_env_step_for_step(env_id, mode):
    """In each autoreset mode, the native vector env == gymnasium's SyncVectorEnv of single envs
    (env i seeded seed + i in both): the same observations, rewards, ends and final observations,
    step for step, through several episode ends."""
    n, seed, limit = 3, 11, 15
    native = gymnasium.make_vec(env_id, num_envs=n, max_episode_steps=limit, autoreset_mode=mode)
    sync = gymnasium.make_vec(
        env_id,
        num_envs=n,
        max_episode_steps=limit,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
    )
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == mode
    nobs, _ = native.reset(seed=seed)
    sobs, _ = sync.reset(seed=seed)
    _assert_tree_equal(nobs, sobs, "reset")
    native.action_space.seed(seed)
    ends = 0
    for t in range(2 * limit + 5):
        actions = native.action_space.sample()
        nobs, nrew, nterm, ntrunc, ninfo = native.step(actions)
        sobs, srew, sterm, strunc, sinfo = sync.step(actions)
        _assert_tree_equal(nobs, sobs, f"obs[{t}]")
        for mine, theirs in ((nrew, srew), (nterm, sterm), (ntrunc, strunc)):
            assert np.array_equal(mine, theirs), t
        assert (
            ("_final_obs" in ninfo)
            == ("_final_obs" in sinfo)
            == (mode == AutoresetMode.SAME_STEP and bool((sterm | strunc).any()))
        )
        for i in np.flatnonzero(sinfo.get("_final_obs", [])):
            _assert_tree_equal(ninfo["final_obs"][i], sinfo["final_obs"][i], f"final_obs[{t}]")
        ended = nterm | ntrunc
        ends += int(ended.sum())
        if mode == AutoresetMode.DISABLED and ended.any():
            with pytest.raises(gymnasium.error.ResetNeeded, match="reset_mask"):
                native.step(actions)
            nobs, _ = native.reset(options={"reset_mask": ended})
            sobs, _ = sync.reset(options={"reset_mask": ended})
            _assert_tree_equal(nobs, sobs, f"reset_mask[{t}]")
    assert ends >= 2 * n  # every env ended at least twice


def test_autoreset_mode_is_gymnasiums_default_unless_asked_and_a_bad_one_is_named():
    assert gymnasium.make_vec(OBF, num_envs=2).metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    same = gymnasium.make_vec(OBF, num_envs=2, autoreset_mode="SameStep")
    assert same.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    # the class's own metadata is not changed by an instance's mode
    assert MineVectorEnv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    with pytest.raises(ValueError, match="autoreset_mode='same'.*NextStep"):
        MineVectorEnv(num_envs=2, autoreset_mode="same")
    envs = MineVectorEnv(num_envs=2)
    with pytest.raises(gymnasium.error.ResetNeeded, match="first reset"):
        envs.reset(options={"reset_mask": np.array([True, False])})
    envs.reset(seed=0)
    with pytest.raises(TypeError, match="numpy bool array, got list"):
        envs.reset(options={"reset_mask": [True, False]})
    with pytest.raises(ValueError, match="at least one True"):
        envs.reset(options={"reset_mask": np.zeros(2, bool)})


def test_gymnasium_vector_wrappers_take_the_native_env_as_they_take_sync_vector_env():
    """The wrappers that refuse same-step autoreset work on the native env in its default mode,
    with SyncVectorEnv's results."""

    def wrapped(vectorization_mode: str) -> gymnasium.vector.VectorEnv:
        envs = gymnasium.make_vec(
            OBF, num_envs=2, max_episode_steps=4, vectorization_mode=vectorization_mode
        )
        envs = vector_wrappers.TransformObservation(
            envs, lambda obs: {**obs, "vector": obs["vector"] * 2}, envs.observation_space
        )
        envs = vector_wrappers.VectorizeTransformObservation(
            envs, gymnasium.wrappers.FilterObservation, filter_keys=["vector", "pov"]
        )
        return vector_wrappers.RecordEpisodeStatistics(
            vector_wrappers.FilterObservation(envs, ["vector"])
        )

    native, sync = wrapped("vector_entry_point"), wrapped("sync")
    for envs in (native, sync):
        obs, _ = envs.reset(seed=5)
        assert set(obs) == {"vector"}
    actions = {"vector": np.full((2, 64), 0.3, np.float32)}
    for t in range(10):
        nobs, nrew, *_, ninfo = native.step(actions)
        sobs, srew, *_, sinfo = sync.step(actions)
        _assert_tree_equal(nobs, sobs, f"obs[{t}]")
        assert np.array_equal(nrew, srew) and ("episode" in ninfo) == ("episode" in sinfo)
    assert list(native.length_queue) == list(sync.length_queue) == [4, 4, 4, 4]


def _craft_vectors(envs, rng: np.random.Generator) -> np.ndarray:
    """Encoded raw actions that craft planks in about half the worlds (so returns differ), else
    no-op."""
    n = envs.num_envs
    raw = RawActions.noop(n)
    raw.craft[:] = np.where(rng.random(n) < 0.5, T.CRAFT.index("planks"), 0)
    # a test may use the world's own encoder
    return envs.unwrapped.core.obfuscator.encode_action(raw)


def test_record_episode_statistics_and_final_obs_under_same_step_autoreset():
    n, limit = 4, 6
    envs = RecordEpisodeStatistics(
        gymnasium.make_vec(
            "mineworld/ObtainDiamondDenseVectorObf-v0",
            num_envs=n,
            max_episode_steps=limit,
            start_inventory={"log": 40},
            info_state=True,
            autoreset_mode="SameStep",
        )
    )
    obs, info = envs.reset(seed=3)
    world = envs.unwrapped.core.world
    # stagger the first episodes: env i's first episode lasts limit - i steps
    world.steps[:] = np.arange(n)
    decode = envs.unwrapped.core.obfuscator.decode_state
    rng = np.random.default_rng(0)
    returns, lengths, crafts = np.zeros(n), np.zeros(n, dtype=int), np.zeros(n, dtype=int)
    seen = []
    for _t in range(3 * limit):
        vectors = _craft_vectors(envs, rng)
        crafted = envs.unwrapped.core.obfuscator.decode_action(vectors).craft > 0
        obs, reward, terminated, truncated, info = envs.step({"vector": vectors})
        assert np.array_equal(reward, 8.0 * crafted)  # 4 planks x 2 each, every time (dense)
        returns += reward
        lengths += 1
        crafts += crafted
        done = terminated | truncated
        if done.any():
            assert np.array_equal(info["_episode"], done) and np.array_equal(
                info["_final_obs"], done
            )
            np.testing.assert_allclose(info["episode"]["r"][done], returns[done])
            assert np.array_equal(info["episode"]["l"][done], lengths[done])
            final = decode(np.stack([o["vector"] for o in info["final_obs"][done]]))["inventory"]
            assert np.array_equal(final[:, T.ITEM["planks"]], 4 * crafts[done])
            assert np.array_equal(final[:, T.ITEM["log"]], 40 - crafts[done])
            assert np.array_equal(info["final_info"]["inventory"][done], final)
            # The returned rows and info already belong to the new episodes.
            fresh = decode(obs["vector"][done])["inventory"]
            assert (fresh[:, T.ITEM["log"]] == 40).all() and (fresh[:, T.ITEM["planks"]] == 0).all()
            assert (info["inventory"][done, T.ITEM["log"]] == 40).all()
            seen += lengths[done].tolist()
            returns[done], lengths[done], crafts[done] = 0, 0, 0
    assert sorted(seen[:n]) == list(range(limit - n + 1, limit + 1)) and set(seen[n:]) == {limit}
    assert list(envs.length_queue) == seen


def test_reset_options_set_the_start_inventory_and_tool():
    env = gymnasium.make(RAW)
    obs, _ = env.reset(
        seed=0, options={"inventory": {"log": 3, "stone_pickaxe": 1}, "equipped": "stone_pickaxe"}
    )
    assert {k: int(v) for k, v in obs["inventory"].items() if v} == {"log": 3, "stone_pickaxe": 1}
    assert obs["equipped_items"]["mainhand"]["type"] == T.HAND["stone_pickaxe"]
    assert obs["equipped_items"]["mainhand"]["maxDamage"] == 131
    obs, _ = env.reset(seed=0)  # options apply to one reset only
    assert all(int(v) == 0 for v in obs["inventory"].values())
    for bad in (
        {"inventory": {"gold": 1}},
        {"inventory": {"log": -1}},
        {"equipped": "sword"},
        {"mode": 1},
    ):
        with pytest.raises(ValueError):
            env.reset(options=bad)
    envs = gymnasium.make_vec(OBF, num_envs=2, info_state=True)
    _, info = envs.reset(seed=0, options={"inventory": {"planks": 5}, "equipped": "air"})
    assert (info["inventory"][:, T.ITEM["planks"]] == 5).all() and (
        info["mainhand"] == T.HAND["air"]
    ).all()


def test_raw_observation_reports_mainhand_damage():
    env = MineEnv(task="ObtainDiamond", obfuscated=False)
    env.reset(seed=1, options={"inventory": {"wooden_pickaxe": 1}, "equipped": "wooden_pickaxe"})
    env.core.world.tool_damage[0, T.HAND["wooden_pickaxe"]] = 17
    obs, *_ = env.step(env.action_space.sample() | {"equip": 0, "craft": 0})
    mainhand = obs["equipped_items"]["mainhand"]
    assert (mainhand["type"], mainhand["damage"], mainhand["maxDamage"]) == (
        T.HAND["wooden_pickaxe"],
        17,
        59,
    )


def test_treechop_env_starts_with_an_iron_axe():
    env = gymnasium.make("mineworld/Treechop-v0")
    obs, _ = env.reset(seed=0)
    assert int(obs["inventory"]["iron_axe"]) == 1
    assert obs["equipped_items"]["mainhand"]["type"] == T.HAND["iron_axe"]


def test_same_seed_same_trajectory_and_different_seeds_differ():
    def rollout(seed: int) -> list[np.ndarray]:
        env = gymnasium.make(OBF)
        obs, _ = env.reset(seed=seed)
        frames = [obs["pov"], obs["vector"]]
        for _ in range(60):
            obs, reward, *_ = env.step(env.action_space.sample())
            frames += [obs["pov"], obs["vector"], np.float32(reward)]
        return frames

    a, b, c = rollout(5), rollout(5), rollout(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_fuzzed_action_vectors_never_crash_and_keep_the_worlds_invariants():
    """20k seeded action vectors over 32 worlds, through autoresets: inside the box, on its corners,
    zeros, integers, and finite values far outside it (clipped); observations stay in their space
    and the world's state stays legal."""
    n, steps = 32, 625
    start = {
        "log": 5,
        "planks": 6,
        "stick": 4,
        "cobblestone": 9,
        "coal": 2,
        "iron_ore": 2,
        "crafting_table": 1,
        "furnace": 1,
        "wooden_pickaxe": 1,
    }  # so that random crafts and placements change something
    envs = gymnasium.make_vec(
        OBF,
        num_envs=n,
        max_episode_steps=100,
        info_state=True,
        start_inventory=start,
        start_equipped="wooden_pickaxe",
    )
    envs.reset(seed=2)
    world = envs.unwrapped.core.world
    at_start, changed = world.inventory.copy(), 0
    rng = np.random.default_rng(2)
    kinds = (
        lambda: rng.uniform(ACTION_LOW, ACTION_HIGH, (n, 64)).astype(np.float32),
        lambda: rng.choice([ACTION_LOW, ACTION_HIGH], (n, 64)).astype(np.float32),
        lambda: np.zeros((n, 64), np.float32),
        lambda: rng.integers(-1, 2, (n, 64)),
        lambda: rng.uniform(-5, 5, (n, 64)) * rng.choice([1, 1e30], (n, 1)),
    )
    for t in range(steps):
        obs, reward, terminated, truncated, info = envs.step({"vector": kinds[t % len(kinds)]()})
        assert envs.observation_space.contains(obs)
        assert np.isfinite(reward).all() and (reward >= 0).all()
        assert (info["inventory"] >= 0).all() and (world.inventory <= T.MAX_COUNT).all()
        assert T.WALKABLE[world.tiles[np.arange(n), world.pos[:, 0], world.pos[:, 1]]].all()
        held = T.MAINHAND_ITEM[world.mainhand]
        assert ((held < 0) | (world.inventory[np.arange(n), np.maximum(held, 0)] > 0)).all()
        changed += int((world.inventory != at_start).any(axis=1).sum())
    assert changed > 0  # the fuzz did craft or place


def test_out_of_box_values_are_clipped_as_minerl_takes_them():
    a, b = gymnasium.make_vec(OBF, num_envs=4), gymnasium.make_vec(OBF, num_envs=4)
    a.reset(seed=3)
    b.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(20):
        wild = rng.uniform(-4, 4, (4, 64))
        obs_a, rew_a, *_ = a.step({"vector": wild})
        obs_b, rew_b, *_ = b.step(
            {"vector": np.clip(wild, ACTION_LOW, ACTION_HIGH).astype(np.float32)}
        )
        assert np.array_equal(obs_a["pov"], obs_b["pov"]) and np.array_equal(rew_a, rew_b)
    raw = gymnasium.make(RAW)
    raw.reset(seed=0)
    noop = raw.action_space.sample() | {k: 0 for k in (*T.KEYS, *T.ENUMS)}
    turned, *_ = raw.step(noop | {"camera": np.array([0.0, 1e9])})
    raw.reset(seed=0)
    same, *_ = raw.step(noop | {"camera": np.array([0.0, 180.0])})
    assert np.array_equal(turned["pov"], same["pov"])


BAD_VECTORS = [  # (vector env batch of 4, what the one-line refusal names)
    (
        lambda z: np.where(np.arange(64) == 5, np.nan, z),
        r"NaN or infinity \(first at index \[0, 5\]: nan\)",
    ),
    (lambda z: np.where(np.arange(64) == 7, -np.inf, z), r"NaN or infinity .*-inf"),
    (lambda z: z.astype(np.complex64), "dtype complex64"),
    (lambda z: z.astype(bool), "dtype bool"),
    (lambda z: z.astype(np.float16), "dtype float16"),
    (lambda z: z.astype(object), "dtype object"),
    (
        lambda z: z.reshape(2, 128),
        r"shape \(2, 128\), expected \(4, 64\) \(one row per env; nothing is reshaped\)",
    ),
    (lambda z: z.reshape(256), r"shape \(256,\), expected \(4, 64\)"),
    (lambda z: z[:, :63], r"shape \(4, 63\), expected \(4, 64\)"),
    (lambda z: z[:3], r"shape \(3, 64\), expected \(4, 64\)"),
]


@pytest.mark.parametrize("bad,message", BAD_VECTORS)
def test_malformed_action_vectors_are_refused_in_one_line(bad, message):
    envs = gymnasium.make_vec(OBF, num_envs=4)
    envs.reset(seed=0)
    with pytest.raises(
        ValueError, match=rf"^action\['vector'\] (has|holds) .*{message}"
    ) as refused:
        envs.step({"vector": bad(np.zeros((4, 64), np.float32))})
    assert "\n" not in str(refused.value)


def test_single_env_takes_one_vector_and_the_dict_keys_are_checked():
    env = gymnasium.make(OBF)
    env.reset(seed=0)
    for shape in ((8, 8), (1, 64), (63,)):
        with pytest.raises(ValueError, match=re.escape(f"has shape {shape}, expected (64,)")):
            env.step({"vector": np.zeros(shape, np.float32)})
    with pytest.raises(ValueError, match=r"missing \['vector'\], unknown \['vec'\]"):
        env.step({"vec": np.zeros(64)})
    with pytest.raises(ValueError, match="an action is a dict"):
        env.step(np.zeros(64))
    env.step({"vector": np.zeros(64, np.int64)})  # integers and float64 are real numbers: taken
    env.step({"vector": np.zeros(64)})


def test_raw_actions_out_of_their_spaces_are_refused():
    envs = gymnasium.make_vec(RAW, num_envs=2)
    envs.reset(seed=0)
    good = envs.action_space.sample()
    cases = [
        ({"forward": np.array([0, 2])}, r"action\['forward'\] = 2 is not one of 0..1"),
        (
            {"craft": np.array([1.7, 0])},
            r"action\['craft'\] = 1.7 is not one of 0..4 \(none, torch",
        ),
        ({"equip": np.array([-1, 0])}, r"action\['equip'\] = -1 is not one of 0..7"),
        ({"camera": np.array([[0, np.nan], [0, 0]])}, r"action\['camera'\] holds NaN"),
        ({"camera": np.zeros(2)}, r"action\['camera'\] has shape \(2,\), expected \(2, 2\)"),
        ({"attack": np.ones(3, int)}, r"action\['attack'\] has shape \(3,\), expected \(2,\)"),
        (
            {"craft": np.array(["planks", "plank"])},
            r"action\['craft'\] = 'plank' is not one of \('none'",
        ),
        ({"craft": np.array(["planks"])}, r"action\['craft'\] has shape \(1,\), expected \(2,\)"),
    ]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            envs.step(good | change)
    # whole floats, bools
    envs.step(good | {"craft": np.array([1.0, 0.0]), "attack": np.array([True, False])})
    envs.step(good | {"craft": np.array(["planks", "none"])})  # MineRL's item names


@pytest.mark.parametrize(
    "make",
    [
        lambda: gymnasium.make_vec(OBF, num_envs=0),
        lambda: mineworld.make_vec_env(OBF, 0),
        lambda: mineworld.make_vec_env("MineRLObtainDiamondVectorObf-v0", 0),
        lambda: gymnasium.make_vec(OBF, num_envs=2, max_episode_steps=0),
        lambda: MineEnv(max_episode_steps=-5),
        lambda: MineVectorEnv(num_envs=2.5),
    ],
)
def test_empty_batches_and_step_limits_below_one_are_refused(make):
    with pytest.raises(ValueError, match=r"(num_envs|max_episode_steps)=.*(>= 1|needs)"):
        make()


def test_render_returns_the_pov():
    env = MineEnv(render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert np.array_equal(env.render(), obs["pov"])


def test_observations_handed_out_do_not_change_with_the_world():
    envs = gymnasium.make_vec(RAW, num_envs=2)
    first, _ = envs.reset(seed=0, options={"inventory": {"log": 1}, "equipped": "air"})
    action = envs.action_space.sample() | {
        "craft": np.full(2, T.CRAFT.index("planks")),
        "equip": np.zeros(2, int),
    }
    envs.step(action)
    assert (first["inventory"]["log"] == 1).all() and (first["inventory"]["planks"] == 0).all()
    assert (first["equipped_items"]["mainhand"]["type"] == T.HAND["air"]).all()


def test_bench_and_calibrate_run():
    assert bench.bench_single(50)[0] > 0 and bench.bench_vector(5, num_envs=4)[0] > 0
    report = calibrate.summarize(*calibrate.random_episodes(2, seed=0, num_envs=2))
    assert report["episodes"] == 2 and report["contract_holds"] == (
        report["mean_score"] <= 5 and report["item_rates"]["wooden_pickaxe"] == 0
    )


def test_pictures_write_png_reads_back(tmp_path):
    image_module = pytest.importorskip("PIL.Image", reason="Pillow is in requirements-viz.txt")
    image = np.arange(5 * 7 * 3, dtype=np.uint8).reshape(5, 7, 3)
    pictures.write_png(tmp_path / "x.png", image)
    with image_module.open(tmp_path / "x.png") as png:
        assert png.format == "PNG" and np.array_equal(np.asarray(png), image)
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]  # no temp file left


def test_the_vector_env_refuses_a_step_before_reset_and_a_seed_of_the_wrong_type():
    envs = gymnasium.make_vec("mineworld/TreechopVectorObf-v0", num_envs=3)
    with pytest.raises(gymnasium.error.ResetNeeded, match="before reset"):
        envs.step({"vector": np.zeros((3, 64), np.float32)})
    with pytest.raises(TypeError, match="'abc'.*not a str"):
        envs.reset(seed="abc")
    with pytest.raises(TypeError, match="1.5.*not a float"):
        envs.reset(seed=[0, 1.5, 2])
    obs, _ = envs.reset(seed=[0, 1, 2])
    envs.step({"vector": np.zeros((3, 64), np.float32)})
    envs.close()
