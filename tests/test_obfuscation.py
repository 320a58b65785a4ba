"""VectorObf: round trips, bounds, a total decoder, key dependence, and the texture key."""

from __future__ import annotations

import numpy as np

from mineworld import items as T
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW, OBS_HIGH, OBS_LOW, Obfuscator
from mineworld.render import make_atlas, render
from mineworld.rules import TASKS, RawActions, WorldBatch


def random_raw(rng: np.random.Generator, n: int) -> RawActions:
    return RawActions(
        keys=rng.random((n, len(T.KEYS))) < 0.5,
        camera=rng.uniform(-180, 180, (n, 2)).astype(np.float32),
        **{k: rng.integers(0, len(v), n) for k, v in T.ENUMS.items()},
    )


def assert_same_action(a: RawActions, b: RawActions, camera_atol: float = 1e-3) -> None:
    assert np.array_equal(a.keys, b.keys)
    np.testing.assert_allclose(a.camera, b.camera, atol=camera_atol)
    for name in T.ENUMS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def assert_valid_action(a: RawActions, n: int) -> None:
    assert a.keys.shape == (n, len(T.KEYS)) and a.keys.dtype == bool
    assert (
        a.camera.shape == (n, 2) and np.isfinite(a.camera).all() and (np.abs(a.camera) <= 180).all()
    )
    for name, values in T.ENUMS.items():
        v = getattr(a, name)
        assert v.shape == (n,) and ((v >= 0) & (v < len(values))).all(), name


def test_action_round_trip_and_bounds():
    obf, rng = Obfuscator(0), np.random.default_rng(0)
    raw = random_raw(rng, 2000)
    # extremes and the turn threshold
    raw.camera[:4] = [[-180, 180], [180, -180], [0, 0], [14.999, 15.0]]
    vectors = obf.encode_action(raw)
    assert vectors.shape == (2000, 64) and vectors.dtype == np.float32
    assert (vectors >= ACTION_LOW).all() and (vectors <= ACTION_HIGH).all()
    assert_same_action(obf.decode_action(vectors), raw)
    # The float32 camera survives closely enough that the turn threshold is decided the same way.
    assert (obf.decode_action(vectors).camera[3] >= T.CAMERA_TURN_DEGREES).tolist() == [False, True]


def test_noop_round_trips():
    obf = Obfuscator(5)
    assert_same_action(
        obf.decode_action(obf.encode_action(RawActions.noop(3))), RawActions.noop(3), 1e-4
    )


def test_decoder_is_total_on_the_whole_box():
    obf, rng = Obfuscator(1), np.random.default_rng(1)
    uniform = rng.uniform(ACTION_LOW, ACTION_HIGH, (4000, 64))
    corners = rng.choice([ACTION_LOW, ACTION_HIGH], (1000, 64))
    edges = np.concatenate(
        [np.zeros((1, 64)), np.full((1, 64), ACTION_HIGH), np.full((1, 64), ACTION_LOW)]
    )
    outside = rng.normal(0, 10, (500, 64))  # out-of-box vectors are clipped, not rejected
    for vectors in (uniform, corners, edges, outside):
        assert_valid_action(obf.decode_action(vectors.astype(np.float32)), len(vectors))
    # Random vectors reach every value of every enum, both states of every key, and both turn
    # directions.
    decoded = obf.decode_action(uniform.astype(np.float32))
    for name, values in T.ENUMS.items():
        assert set(np.unique(getattr(decoded, name))) == set(range(len(values))), name
    assert decoded.keys.any(axis=0).all() and (~decoded.keys).any(axis=0).all()
    yaw = decoded.camera[:, 1]
    assert (yaw >= T.CAMERA_TURN_DEGREES).any() and (yaw <= -T.CAMERA_TURN_DEGREES).any()


def test_different_keys_give_different_encodings():
    raw = random_raw(np.random.default_rng(2), 500)
    a, b = Obfuscator(0), Obfuscator(1)
    va, vb = a.encode_action(raw), b.encode_action(raw)
    assert np.abs(va - vb).mean() > 0.1
    assert np.array_equal(Obfuscator(0).encode_action(raw), va)  # a key is deterministic
    wrong = b.decode_action(va)  # decoding under the wrong key scrambles the action
    assert (wrong.craft != raw.craft).mean() > 0.5 and (wrong.keys != raw.keys).mean() > 0.2
    inventory = np.full((1, T.N_ITEMS), 3)
    sa = a.encode_state(inventory, np.array([2]), np.array([7]))
    sb = b.encode_state(inventory, np.array([2]), np.array([7]))
    assert np.abs(sa - sb).mean() > 0.1


def test_state_round_trip_and_bounds():
    obf, rng = Obfuscator(3), np.random.default_rng(3)
    n = 3000
    inventory = rng.integers(0, 65, (n, T.N_ITEMS)) * (rng.random((n, T.N_ITEMS)) < 0.5)
    inventory[0] = 0
    inventory[1] = T.MAX_COUNT  # every count at the inventory's maximum: still inside the box
    inventory[2, :6] = [1, 63, 64, 65, 500, 2304]
    mainhand = rng.integers(0, len(T.MAINHAND), n)
    damage = rng.integers(0, T.MAX_DAMAGE[mainhand] + 1)
    vectors = obf.encode_state(inventory, mainhand, damage)
    assert vectors.shape == (n, 64) and vectors.dtype == np.float32
    assert (vectors >= OBS_LOW).all() and (vectors <= OBS_HIGH).all()
    state = obf.decode_state(vectors)
    small = inventory <= 64
    assert np.array_equal(
        state["inventory"][small[:, : T.N_INVENTORY]],
        inventory[:, : T.N_INVENTORY][small[:, : T.N_INVENTORY]],
    )
    # big stacks
    np.testing.assert_allclose(state["inventory"], inventory[:, : T.N_INVENTORY], rtol=2e-3)
    assert np.array_equal(state["mainhand"], mainhand)
    assert np.array_equal(state["damage"], damage)
    assert np.array_equal(state["maxDamage"], T.MAX_DAMAGE[mainhand])


def test_state_vector_ignores_the_hidden_diamond_column():
    obf = Obfuscator(0)
    inventory = np.zeros((2, T.N_ITEMS), dtype=np.int64)
    inventory[1, T.ITEM["diamond"]] = 1
    v = obf.encode_state(inventory, np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64))
    assert np.array_equal(v[0], v[1])


def test_texture_key_remaps_the_palette_but_not_the_layout():
    base, other = make_atlas(0), make_atlas(1)
    assert base.shape == other.shape and base.dtype == other.dtype == np.uint8
    assert not np.array_equal(base, other) and not np.array_equal(make_atlas(1), make_atlas(2))
    assert np.array_equal(make_atlas(1), other)
    world = WorldBatch(4, TASKS["ObtainDiamond"])
    world.reset_worlds(np.arange(4), np.arange(4))
    frames0 = render(world.tiles, world.pos, world.facing, base)
    frames1 = render(world.tiles, world.pos, world.facing, other)
    assert frames0.shape == frames1.shape == (4, 64, 64, 3)
    assert (frames0 != frames1).any(axis=-1).mean() > 0.5
    # Same scene, same layout: compare which of the 81 screen tiles look alike under each palette.
    tile0 = (
        frames0[:, :63, :63]
        .reshape(4, 9, 7, 9, 7, 3)
        .transpose(0, 1, 3, 2, 4, 5)
        .reshape(4, 81, -1)
    )
    tile1 = (
        frames1[:, :63, :63]
        .reshape(4, 9, 7, 9, 7, 3)
        .transpose(0, 1, 3, 2, 4, 5)
        .reshape(4, 81, -1)
    )
    same0 = (tile0[:, :, None] == tile0[:, None]).all(-1)
    same1 = (tile1[:, :, None] == tile1[:, None]).all(-1)
    assert np.array_equal(same0, same1)  # equal tiles stay equal and distinct ones distinct


def test_a_large_batch_encodes_as_its_small_batches_do_and_leaves_numpys_threads_alone():
    """The mixing products run on one BLAS thread (batches of hundreds of envs are where numpy would
    split them over threads): the vectors of 400 envs are those of the same envs in batches of 50,
    bit for bit, and numpy's own thread setting is as it was."""
    from dataclasses import fields

    from threadpoolctl import threadpool_info

    before = [lib["num_threads"] for lib in threadpool_info()]
    obf, rng, n = Obfuscator(7), np.random.default_rng(4), 400
    raw = random_raw(rng, n)
    inventory = rng.integers(0, 65, (n, T.N_INVENTORY))
    mainhand = rng.integers(0, len(T.MAINHAND), n)
    damage = rng.integers(0, 250, n)
    actions, states = obf.encode_action(raw), obf.encode_state(inventory, mainhand, damage)
    decoded = obf.decode_action(actions)
    for rows in np.split(np.arange(n), n // 50):
        part = RawActions(**{f.name: getattr(raw, f.name)[rows] for f in fields(RawActions)})
        assert np.array_equal(obf.encode_action(part), actions[rows])
        assert np.array_equal(
            obf.encode_state(inventory[rows], mainhand[rows], damage[rows]), states[rows]
        )
        assert np.array_equal(obf.decode_action(actions[rows]).camera, decoded.camera[rows])
    assert [lib["num_threads"] for lib in threadpool_info()] == before
