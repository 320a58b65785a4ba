"""Unit tests of the seihai package: phase division on synthetic rewards with known answers,
codebook and artifact I/O."""

import argparse

import numpy as np
import pytest

import mineworld.data
import seihai


def synthetic_demo(
    logs: int, cobble: int, extra_sticks: bool = False
) -> tuple[np.ndarray, np.ndarray, dict]:
    """(dense, sparse, expected) of a scripted demo: chop ``logs``, craft planks x3, table, sticks,
    wooden pickaxe, dig ``cobble``, stone pickaxe, furnace, iron ore, then idle."""
    events = [("log", 1, 1)] + [("log", 1, 0)] * (logs - 1)
    events += [
        ("planks", 8, 2),
        ("planks", 8, 0),
        ("idle", 0, 0),
        ("planks", 8, 0),
        ("table", 4, 4),
        ("sticks", 16, 4),
        ("place", 0, 0),
        ("wooden_pickaxe", 8, 8),
        ("idle", 0, 0),
    ]
    events += [("cobble", 16, 16)] + [("cobble", 16, 0)] * (cobble - 1)
    if extra_sticks:
        events.insert(3, ("log_and_planks", 9, 0))
    events += [
        ("stone_pickaxe", 32, 32),
        ("idle", 0, 0),
        ("furnace", 32, 32),
        ("iron_ore", 64, 64),
        ("idle", 0, 0),
    ]
    dense = np.array([d for _, d, _ in events], dtype=np.float32)
    sparse = np.array([s for _, _, s in events], dtype=np.float32)
    names = [n for n, _, _ in events]
    return dense, sparse, {"names": names}


def test_division_points_known_answer():
    dense, sparse, info = synthetic_demo(logs=4, cobble=11)
    names = info["names"]
    points = seihai.division_points(dense, sparse, log_threshold=3, stone_threshold=11)
    # Observation i follows step i-1: the third log is step 2, so CraftWoodenPickaxe starts at
    # observation 3.
    assert points[0] == 3
    assert points[1] == names.index("wooden_pickaxe") + 1
    last_cobble = len(names) - 1 - names[::-1].index("cobble")
    # the 11th cobblestone; the earlier 16 (sticks) is not counted
    assert points[2] == last_cobble + 1
    assert points[3] == names.index("furnace") + 1
    labels = seihai.phase_labels(points, len(dense) + 1)
    assert labels[0] == seihai.CHOP_TREE and labels[-1] == seihai.RANDOM_SEARCH
    assert (np.diff(labels) >= 0).all()
    assert np.bincount(labels, minlength=5).tolist() == [
        3,
        points[1] - 3,
        points[2] - points[1],
        points[3] - points[2],
        len(dense) + 1 - points[3],
    ]


def test_division_points_unreached_and_monotone():
    dense, sparse, _ = synthetic_demo(logs=3, cobble=5)
    points = seihai.division_points(dense, sparse, log_threshold=3, stone_threshold=11)
    n_obs = len(dense) + 1
    # 5 cobblestones never reach 11, so DigStone lasts to the end: the stone tools made anyway do
    # not start CraftStonePickaxe before DigStone has ended (points stay ordered).
    assert points[2] == n_obs and points[3] == n_obs
    nothing = np.zeros(10, dtype=np.float32)
    assert seihai.division_points(nothing, nothing, 3, 11).tolist() == [11, 11, 11, 11]


def test_log_counted_when_it_shares_a_step_with_a_craft():
    dense, sparse, _ = synthetic_demo(logs=2, cobble=11, extra_sticks=True)
    events = seihai.reward_events(dense, sparse)
    assert events.logs.sum() == 3
    assert seihai.division_points(dense, sparse, 3, 11)[0] == 4


def test_learn_thresholds_are_minimums():
    demos = [
        synthetic_demo(logs=5, cobble=12)[:2],
        synthetic_demo(logs=3, cobble=14)[:2],
        synthetic_demo(logs=4, cobble=11)[:2],
    ]
    thresholds = seihai.learn_thresholds(demos)
    assert (thresholds.log_threshold, thresholds.stone_threshold) == (3, 11)
    assert thresholds.log_support == 3 and thresholds.source == "stone_tools"
    with pytest.raises(ValueError, match="cannot be learned"):
        seihai.learn_thresholds([(np.zeros(5), np.zeros(5))])


def _codebook_arrays(rng):
    return {
        "discrete_actions": rng.uniform(-1, 1, (60, 64)),
        "craft_wooden_actions": rng.uniform(-1, 1, (5, 64)),
        "craft_stone_actions": rng.uniform(-1, 1, (3, 64)),
    }


def test_codebook_roundtrip_and_refusal(tmp_path):
    rng = np.random.default_rng(0)
    meta = {"obf_key": 7, "data_fingerprint": "abc", "log_threshold": 3, "stone_threshold": 11}
    path = tmp_path / "sub" / "codebooks.npz"
    saved = seihai.save_codebooks(path, _codebook_arrays(rng), meta)
    loaded = seihai.load_codebooks(path, expect={"obf_key": 7, "data_fingerprint": "abc"})
    assert loaded.fingerprint == saved.fingerprint
    assert loaded.discrete_actions.shape == (60, 64) and loaded.craft_stone_actions.shape == (3, 64)
    assert (loaded.log_threshold, loaded.stone_threshold) == (3, 11)
    assert [p.name for p in path.parent.iterdir()] == ["codebooks.npz"]  # no temp file left behind
    with pytest.raises(seihai.ArtifactMismatchError, match="obf_key"):
        seihai.load_codebooks(path, expect={"obf_key": 8})
    with pytest.raises(FileNotFoundError, match="discretize.py"):
        seihai.load_codebooks(tmp_path / "missing.npz")
    other = seihai.save_codebooks(tmp_path / "other.npz", _codebook_arrays(rng), meta)
    assert other.fingerprint != saved.fingerprint


def test_artifact_roundtrip_and_refusal(tmp_path):
    args = argparse.Namespace(seed=3, lr=0.1)
    meta = seihai.provenance("craft_wooden.py", args, obf_key=1, codebook_fingerprint="x")
    path = tmp_path / "a.pt"
    seihai.save_artifact(path, {"weights": np.arange(3)}, meta)
    payload, loaded = seihai.load_artifact(
        path, expect={"codebook_fingerprint": "x"}, script="craft_wooden.py"
    )
    assert payload["weights"].tolist() == [0, 1, 2] and loaded["flags"] == {"seed": 3, "lr": 0.1}
    with pytest.raises(seihai.ArtifactMismatchError, match="codebook_fingerprint"):
        seihai.load_artifact(path, expect={"codebook_fingerprint": "y"})
    with pytest.raises(seihai.ArtifactMismatchError, match="script"):
        seihai.load_artifact(path, script="scheduler.py")
    assert seihai.load_artifact(path, payload_keys=("weights",))[0]["weights"].tolist() == [0, 1, 2]
    with pytest.raises(
        seihai.ArtifactMismatchError, match=r"lacks \['allowed'\].*older craft_wooden.py"
    ):
        seihai.load_artifact(path, payload_keys=("weights", "allowed"))


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    path = tmp_path / "x.json"
    seihai.write_json(path, {"a": 1})

    def fail(tmp):
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        mineworld.data.atomic_write(path, fail)
    assert path.read_text().strip().startswith("{") and len(list(tmp_path.iterdir())) == 1


def test_inventory_changed():
    a = np.zeros((3, 64), dtype=np.float32)
    b = a.copy()
    b[1, 5] = 0.01
    assert seihai.inventory_changed(a, b).tolist() == [False, True, False]


def _true_points(inventory: np.ndarray, log_threshold: int, stone_threshold: int) -> list[int]:
    """The division points from the decoded inventory (tests may decode; agents may not)."""
    from mineworld.items import INVENTORY_ITEMS

    col = {name: INVENTORY_ITEMS.index(name) for name in INVENTORY_ITEMS}
    gained = np.vstack(
        [np.zeros((1, inventory.shape[1]), np.int64), np.maximum(np.diff(inventory, axis=0), 0)]
    )
    collected = np.cumsum(gained, axis=0)
    held_ever = np.maximum.accumulate(inventory > 0, axis=0)
    n = len(inventory)

    def first(mask):
        hit = np.flatnonzero(mask)
        return int(hit[0]) if hit.size else n

    wooden = first(held_ever[:, col["wooden_pickaxe"]])
    cobble_since = collected[:, col["cobblestone"]] - (
        collected[wooden, col["cobblestone"]] if wooden < n else 0
    )
    points = [
        first(collected[:, col["log"]] >= log_threshold),
        wooden,
        first((np.arange(n) >= wooden) & (cobble_since >= stone_threshold)),
        first(held_ever[:, col["stone_pickaxe"]] & held_ever[:, col["furnace"]]),
    ]
    return np.maximum.accumulate(points).tolist()


def test_division_points_match_the_true_inventory(tiny_dataset):
    from mineworld.items import INVENTORY_ITEMS
    from mineworld.obfuscation import Obfuscator

    demos = seihai.load_demos(tiny_dataset)
    thresholds = seihai.learn_thresholds(list(zip(demos.dense_rewards, demos.sparse_rewards)))
    assert thresholds.source == "stone_tools"
    decoder = Obfuscator(demos.env_kwargs["obf_key"])
    tr = demos.transitions
    true_logs = []
    for i, name in enumerate(demos.names):
        rows = np.flatnonzero(tr["trajectory"] == i)
        vectors = np.vstack([tr["obs_vector"][rows], tr["next_obs_vector"][rows[-1:]]])
        inventory = decoder.decode_state(vectors)["inventory"]
        expected = _true_points(inventory, thresholds.log_threshold, thresholds.stone_threshold)
        got = seihai.division_points(
            demos.dense_rewards[i],
            demos.sparse_rewards[i],
            thresholds.log_threshold,
            thresholds.stone_threshold,
        )
        # A batch of sticks crafted after the wooden pickaxe is also a dense 16, counted as a
        # cobblestone (the documented ambiguity): the stone points are exact only in demos without
        # one.
        sticks = INVENTORY_ITEMS.index("stick")
        recrafted = (
            (np.diff(inventory[expected[1] :, sticks]) > 0).any()
            if expected[1] < len(inventory)
            else False
        )
        compared = 2 if recrafted else 4
        assert got.tolist()[:compared] == expected[:compared], name
        done = expected[3]
        # the threshold is learned from the demos that made both stone tools
        if done < len(inventory):
            true_logs.append(
                np.maximum(np.diff(inventory[: done + 1, INVENTORY_ITEMS.index("log")]), 0).sum()
            )
    assert thresholds.log_threshold == min(true_logs)


@pytest.mark.parametrize("shift", [0.5, -1.0])
def test_demo_rewards_that_are_not_item_values_are_refused_naming_the_file(
    tiny_dataset, tmp_path, shift
):
    import json
    import shutil

    from mineworld import data

    shutil.copytree(tiny_dataset, tmp_path / "data")
    name = data.make(seihai.OBTAIN_DIAMOND_DENSE, tmp_path / "data").get_trajectory_names()[2]
    directory = tmp_path / "data" / seihai.OBTAIN_DIAMOND_DENSE / name
    npz = directory / data.NPZ_FILE
    with np.load(npz) as f:
        arrays = dict(f)
    arrays["reward"] = arrays["reward"] + np.float32(shift) * (
        np.arange(len(arrays["reward"])) == 4
    )
    np.savez(npz, **arrays)
    meta = json.loads((directory / data.METADATA_FILE).read_text())
    meta.update(
        {data.NPZ_SHA256_KEY: data.file_sha256(npz), data.NPZ_BYTES_KEY: npz.stat().st_size}
    )
    # as a writer with a bug would record it
    (directory / data.METADATA_FILE).write_text(json.dumps(meta))
    with pytest.raises(
        data.DatasetError, match=rf"^{npz}: reward .* at step 4 is not a whole number >= 0"
    ):
        seihai.load_demos(str(tmp_path / "data"))


def test_env_memory_grows_resets_and_starts_afresh_on_a_new_batch_size():
    memory = seihai.EnvMemory(step=np.int64(7), state=np.zeros(2, np.float32))
    rows, fresh = memory.rows(3)
    assert rows.tolist() == [0, 1, 2] and fresh.all() and memory["step"].tolist() == [7, 7, 7]
    memory["step"][rows] = [1, 2, 3]
    # envs 1 and 4 of a larger set: 4 is new, 1 is not, and a reset flag restarts 1
    rows, fresh = memory.rows(2, np.array([False, False]), np.array([1, 4]))
    assert fresh.tolist() == [False, True] and memory["step"].tolist() == [1, 2, 3, 7, 7]
    _, fresh = memory.rows(2, np.array([True, False]), np.array([1, 4]))
    assert fresh.tolist() == [True, False] and memory["step"][1] == 7
    assert memory["state"].shape == (5, 2)
    # a call without env ids on a batch of another size starts every env afresh
    rows, fresh = memory.rows(2)
    assert fresh.all() and rows.tolist() == [0, 1]


def test_goal_success_rates_count_every_goal_in_one_rollout_and_stop_when_all_are_met():
    class Envs:
        """Env i pays 1 at step i + 1 and 2 at step 2 (i + 1); episodes never end."""

        num_envs = 3

        def reset(self, seed):
            self.t = 0
            return {"vector": np.zeros((3, 64), np.float32)}, {}

        def step(self, action):
            self.t += 1
            i = np.arange(3)
            reward = (self.t == i + 1) * 1.0 + (self.t == 2 * (i + 1)) * 2.0
            return {"vector": np.zeros((3, 64), np.float32)}, reward, *[np.zeros(3, bool)] * 2, {}

    acted = []

    class Policy:
        def act(self, obs, reset_mask, env_ids):
            acted.append(env_ids.tolist())
            return np.zeros((len(env_ids), 64), np.float32)

    rates = seihai.goal_success_rates(Policy(), Envs(), 0, 5, {"one": (1, 1), "two": (2, 1)})
    assert rates["one"]["success_rate"] == 1.0 and rates["two"]["success_rate"] == 2 / 3
    assert rates["two"]["mean_steps_to_success"] == 3.0  # steps 2 and 4
    # env 0 is done after step 2, env 1 after step 4; env 2 plays the whole budget
    assert acted == [[0, 1, 2], [0, 1, 2], [1, 2], [1, 2], [2]]
    assert rates["env_steps"] == 3 + 3 + 2 + 2 + 1 and rates["batched_steps"] == 5


def _phased(
    trajectory: list[int], phase: list[int], changed: list[bool]
) -> seihai.PhasedTransitions:
    """Demo transitions of two demos, "a" and "b", with these phases and vector changes."""
    n, trajectory = len(trajectory), np.array(trajectory)
    return seihai.PhasedTransitions(
        obs_vector=np.zeros((n, 64), np.float32),
        action_vector=np.zeros((n, 64), np.float32),
        next_obs_vector=np.zeros((n, 64), np.float32),
        trajectory=trajectory,
        step=np.concatenate([np.arange((trajectory == t).sum()) for t in (0, 1)]),
        phase=np.array(phase),
        changed=np.array(changed),
        dense_reward=np.zeros(n, np.int64),
        names=["a", "b"],
        points={},
    )


def test_crafting_caps_are_a_quantile_of_each_demos_uses_of_each_craft():
    # demo a crafts 0, 0, 1 in phase 1 (and a 0 in phase 0); demo b crafts 1 once; one of b's
    # steps with craft 0 changes nothing and is not a use
    data = _phased(
        [0, 0, 0, 0, 1, 1, 1],
        [0, 1, 1, 1, 1, 1, 1],
        [True, True, True, True, True, False, False],
    )
    centroids = np.stack([np.zeros(64), np.ones(64)]).astype(np.float32)
    data.action_vector[[0, 1, 2, 5]] = 0.0
    data.action_vector[[3, 4]] = 1.0
    assert seihai.crafting_caps(data, 1, centroids, 1.0).tolist() == [2, 1]
    assert seihai.crafting_caps(data, 1, centroids, 0.0).tolist() == [0, 1]
    with pytest.raises(ValueError, match="no demo reaches phase DigStone"):
        seihai.crafting_caps(data, seihai.DIG_STONE, centroids, 1.0)


def test_phase_patience_is_a_quantile_of_the_demos_phase_lengths():
    # demo 0: phases 0, 0, 1; demo 1: phases 0, 1, 1, 1; no demo reaches phase 2
    data = _phased([0, 0, 0, 1, 1, 1, 1], [0, 0, 1, 0, 1, 1, 1], [False] * 7)
    never = np.iinfo(np.int64).max  # no demo reaches phase 2: only its reward opens its gate
    assert seihai.phase_patience(data, 3, 1.0).tolist() == [2, 3, never]
    assert seihai.phase_patience(data, 3, 0.0).tolist() == [1, 1, never]


def test_phase_changes_count_the_vector_changes_in_each_phase_of_each_demo():
    data = _phased(
        [0, 0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 0, 1, 1], [True, False, True, True, True, True, True]
    )
    assert seihai.phase_changes(data, 3, 1.0).tolist() == [2, 2, np.iinfo(np.int64).max]
    assert seihai.phase_changes(data, 3, 0.0).tolist() == [1, 1, np.iinfo(np.int64).max]


def test_phase_stalls_are_the_longest_unchanged_runs_of_each_phase():
    data = _phased(
        [0, 0, 0, 0, 0, 1, 1, 1, 1],
        [0, 0, 0, 0, 1, 0, 0, 1, 1],
        [False, False, True, False, True, True, True, False, False],
    )
    # demo a: ChopTree runs 2 and 1, CraftWoodenPickaxe 0 (at least 1); demo b: 0, then 2
    assert seihai.phase_stalls(data, 3, 1.0).tolist() == [2, 2, np.iinfo(np.int64).max]
    assert seihai.phase_stalls(data, 3, 0.0).tolist() == [1, 1, np.iinfo(np.int64).max]


class _CountdownEnvs:
    """A batched env whose row i ends its episode after ``lengths[i]`` steps, paying 1 a step; its
    observation is the step count within the episode (a new episode's first is 0), its final
    observation in info["final_obs"] as gymnasium's same-step autoreset gives it."""

    def __init__(self, lengths: list[int]):
        self.lengths, self.t = np.array(lengths), np.zeros(len(lengths), dtype=np.int64)

    def obs(self) -> dict[str, np.ndarray]:
        return {"vector": self.t[:, None].astype(np.float32).repeat(2, axis=1)}

    def step(self, action: dict[str, np.ndarray]):
        self.t += 1
        ended = self.t >= self.lengths
        final = [
            {"vector": np.full(2, t, np.float32)} if e else None for t, e in zip(self.t, ended)
        ]
        self.t[ended] = 0
        reward = np.ones(len(self.t))
        return self.obs(), reward, ended, np.zeros_like(ended), {"final_obs": final}


def test_step_repeated_ends_a_transition_at_its_episodes_last_observation():
    """Row 0 ends on the second of three repeats: its transition ends at that episode's last
    observation, its count splits 2 (the ended episode) and 1 (the next); row 1 plays on."""
    envs = _CountdownEnvs([2, 10])
    obs, counts, new_counts, next_obs, terminated, ended = seihai.step_repeated(
        envs, np.zeros((2, 64)), 3, lambda r: np.rint(r).astype(np.int64)
    )
    assert ended.tolist() == [True, False] and terminated.tolist() == [True, False]
    assert counts.tolist() == [2, 3] and new_counts.tolist() == [1, 0]
    assert next_obs["vector"][:, 0].tolist() == [2, 3]  # the ended episode's last, the others' now
    assert obs["vector"][:, 0].tolist() == [1, 3]  # where the rows are now: row 0 one step in
