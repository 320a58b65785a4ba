"""bench.py and hierarchy/limits.py: the limit microbenchmarks on tiny shapes, the evaluations'
step counters they are multiplied by, and the table arithmetic on synthetic stages (the whole
benchmark is the pipeline itself: too long for a test)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import bench
import choptree
import digstone
import flat_bc
import run_hierarchy
import search_ore
import seihai
from hierarchy import limits
from hierarchy.components import HELD
from hierarchy.limits import COMPONENTS
from hierarchy.play import evaluate

TINY_NETWORK = ["--channels", "4", "4", "4", "--hidden", "8", "--batch-size", "4", "--threads", "1"]
ENV_KWARGS = {"env_id": seihai.ENV_ID, "obf_key": 0, "texture_key": 0}


def _positive_finite(x: float) -> bool:
    return math.isfinite(x) and x > 0


def test_gradient_step_limits_on_tiny_networks():
    before = torch.get_rng_state()
    sqil = limits.sqil_step_seconds(vars(choptree.parse_args(TINY_NETWORK)), 5, calls=3)
    assert torch.equal(torch.get_rng_state(), before)  # the training's draws are untouched
    codebook = np.random.default_rng(0).uniform(-1, 1, (5, 64)).astype(np.float32)
    steps = [
        sqil,
        limits.sqil_step_seconds(
            vars(choptree.parse_args(TINY_NETWORK + ["--obs-vector"])), 5, calls=3
        ),
        # the minibatch in two shards at once (--data-parallel)
        limits.sqil_step_seconds(
            vars(choptree.parse_args(TINY_NETWORK + ["--threads", "2", "--data-parallel"])), 5, 3
        ),
        limits.larmi_step_seconds(
            "digstone", vars(digstone.parse_args(TINY_NETWORK)), codebook, calls=3
        ),
        limits.larmi_step_seconds(
            "search_ore", vars(search_ore.parse_args(TINY_NETWORK)), codebook, calls=3
        ),
        limits.bc_step_seconds(vars(flat_bc.parse_args(TINY_NETWORK)), 5, calls=3),
        limits.bc_step_seconds(
            vars(flat_bc.parse_args(TINY_NETWORK + ["--memory", "gru", "--seq-len", "2"])),
            5,
            calls=3,
        ),
    ]
    assert all(_positive_finite(s) for s in steps), steps


def test_forward_and_world_limits():
    model = choptree.QNetwork(1, 5, [4, 4, 4], 8)
    per_row = limits.forward_seconds_per_row(
        model, (limits.random_frames(6, 1),), threads=1, calls=3
    )
    world = limits.world_seconds(seihai.ENV_ID, ENV_KWARGS, batch=2, steps=3)
    assert _positive_finite(per_row) and all(_positive_finite(v) for v in world.values()), (
        per_row,
        world,
    )
    assert not model.training  # measured as it acts


def test_precisions_times_both_networks_at_both_precisions(tmp_path, capsys):
    out = tmp_path / "precisions.json"
    args = bench.parse_args(
        ["--precisions", "--threads", "1", "--limit-calls", "5", "--json", str(out)]
    )
    report = bench.main(args)
    best = report["best"]
    assert (
        set(best) == {"float32", "bfloat16"} and best["float32"].keys() == best["bfloat16"].keys()
    )
    assert {"choptree step ms", "digstone step ms", "digstone acting us a row at 200"} <= set(
        best["float32"]
    )
    assert all(v > 0 for p in best.values() for v in p.values())
    assert "| choptree step ms |" in capsys.readouterr().out
    assert len(json.loads(out.read_text())["rounds"]) == 3
    # at 2 threads the SQIL step is timed in one pass (the default) and in two shards
    two = limits.precision_limits(2, 1, ("float32",), rows=(2,))["float32"]
    assert two["choptree step ms"] > 0 and two["choptree step ms, in shards"] > 0


def test_evaluation_limit_adds_network_rows_and_world_steps():
    world = {"reset_seconds": 2.0, "step_seconds": 0.5}
    assert limits.evaluation_limit_seconds([(10, 0.1), (5, 0.2)], 3, 1, world) == pytest.approx(
        1 + 1 + 2 + 1.5
    )
    assert limits.evaluation_limit_seconds([], 4, 2, world) == pytest.approx(4 + 2)


class _CountingPolicy(seihai.RandomCodebookPolicy):
    """Uniform codebook actions, counting the rows it was asked to act on."""

    def __init__(self):
        super().__init__(np.random.default_rng(0).uniform(-1, 1, (4, 64)).astype(np.float32), 0)
        self.rows = 0

    def act(self, obs, reset_mask=None, env_ids=None):
        self.rows += len(obs["pov"])
        return super().act(obs, reset_mask, env_ids)


def test_evaluations_count_the_steps_they_acted():
    policy = _CountingPolicy()
    result = evaluate(policy, seihai.ENV_ID, ENV_KWARGS, episodes=3, max_steps=6, seed=0)
    assert result["env_steps"] == policy.rows and result["batched_steps"] == 6
    policy = _CountingPolicy()
    crafted = seihai.crafting_success_rate(
        policy, ENV_KWARGS, {}, None, episodes=3, max_steps=4, seed=0, goal_reward=seihai.IRON_ORE
    )
    # Every row of the batch acts each step, finished or not; only the running episodes' steps
    # count.
    assert policy.rows == 3 * crafted["batched_steps"] == 12 and 0 < crafted["env_steps"] <= 12
    assert _positive_finite(crafted["wall_seconds"])


def test_dataset_counts_and_demonstrator_rate(tiny_dataset):
    import mineworld.data

    expected = sum(
        len(mineworld.data.make(env, data_dir=tiny_dataset).load_trajectory(name))
        for env in (seihai.TREECHOP, seihai.OBTAIN_DIAMOND)
        for name in mineworld.data.make(env, data_dir=tiny_dataset).get_trajectory_names()
    )
    assert limits.dataset_steps(tiny_dataset) == (6, expected) and expected > 0
    assert _positive_finite(limits.demonstrator_steps_per_second(tiny_dataset, episodes_per_task=1))


def test_table_of_synthetic_stages():
    rows = [
        bench.stage_row("choptree", 12.0, 1000, "env frames", 10.0, 5.0, "SQIL"),
        bench.stage_row("discretize", 3.0, note="no limit: K-means"),
        bench.stage_row("evaluate SEIHAI", 4.0, 400, "env steps", 4.0, 3.0, "8 episodes"),
    ]
    assert rows[0]["throughput"] == 100 and rows[0]["limit"] == 200 and rows[0]["ratio"] == 0.5
    assert rows[1]["ratio"] is None and rows[2]["ratio"] == pytest.approx(0.75)
    total = bench.total_row(rows, 20.0)
    assert total["ratio"] == pytest.approx((5 + 3) / (10 + 4)) and total["measured_seconds"] == 14
    table = bench.format_table(rows, total).splitlines()
    assert len(table) == 2 + len(rows) + 1
    assert (
        "| choptree | 12.0 s | 1,000 env frames in 10.0 s | 100/s | 200/s | 50% | SQIL |"
        == table[2]
    )
    assert "| n/a | n/a | no limit: K-means |" in table[3] and "75%" in table[4]
    assert table[-1].startswith("| **total** | **20.0 s** |") and "**57%**" in table[-1]


class _FixedLimits:
    """Limits with a fixed world and a network cost per row that falls with the batch."""

    def per_row(self, name: str, batch: int) -> float:
        return 1.0 / batch

    def evaluation(self, networks, batch, batched_steps):
        world = {"reset_seconds": 1.0, "step_seconds": 0.5}
        return limits.evaluation_limit_seconds(
            [(steps, self.per_row(n, batch)) for n, steps in networks], batched_steps, 1, world
        )


def test_the_own_batch_limit_charges_each_agent_its_mean_rows_per_call():
    result = {
        "env_steps": 100,
        "episodes": 10,
        "batched_steps": 10,
        "agent_steps": {"ChopTree": 60, "DigStone": 40, "CraftStonePickaxe": 0},
        "agent_calls": {"ChopTree": 10, "DigStone": 20, "CraftStonePickaxe": 0},
    }
    agents = [("ChopTree", "choptree"), ("DigStone", "digstone")]
    seconds = bench.own_batch_limit(result, "scheduler", agents, _FixedLimits())
    # the scheduler on every step at the whole batch, the world, then 60 rows at 6 a call and
    # 40 rows at 2 a call
    assert seconds == pytest.approx(100 / 10 + 1 + 10 * 0.5 + 60 / 6 + 40 / 2)
    whole = _FixedLimits().evaluation(
        [("scheduler", 100), ("choptree", 60), ("digstone", 40)], 10, 10
    )
    assert whole == pytest.approx(10 + 1 + 5 + 10) and whole < seconds  # fewer rows, dearer rows


def test_methods_pick_the_benchmarked_pipeline():
    every = bench.pipeline_flags(bench.parse_args([]), Path("d"), Path("a"))
    assert every[0] == "--compare"
    extended = bench.pipeline_flags(
        bench.parse_args(["--methods", "SEIHAI (extended)", "--quick"]), Path("d"), Path("a")
    )
    parsed = run_hierarchy.parse_args(extended)
    assert parsed.methods == ["SEIHAI (extended)"] and not parsed.compare and parsed.quick


def test_every_artifact_a_pipeline_can_make_has_its_limit_component():
    # the retrained searches of self-imitation (either iron search, as the choice keeps it) and
    # the fine-tuned searches are made under names no HierarchySpec lists
    tag = seihai.hash_strings([HELD])[:8]
    made = {f"{stem}_own_{tag}" for stem in ("search_iron", "search_iron_colour", "search_diamond")}
    tuned = {"finetune_search_diamond", "finetune_random_search"}
    assert made | tuned | {"search_diamond", "choptree", "discretize"} <= set(COMPONENTS)
    assert {COMPONENTS[name].module for name in tuned} == {"finetune_search"}
    assert COMPONENTS["finetune_search_diamond"].artifact == f"search_diamond_finetuned_{tag}.pt"
    assert COMPONENTS[f"search_diamond_own_{tag}"].artifact == f"search_diamond_own_{tag}.pt"
