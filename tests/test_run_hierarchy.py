"""run_hierarchy.py: milestones read from sparse rewards, Table 3 arithmetic, and the whole pipeline
end to end on the tiny dataset (quick sizes): it makes every artifact, plays, and a second run
reuses them."""

import dataclasses
import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.stats
import torch
from conftest import TINY, codebooks_in

import craft_iron
import film_hierarchy
import finetune_search
import flat_bc
import mineworld
import run_hierarchy as rh
import seihai
from hierarchy.components import AGENTS, BASELINES, CODEBOOKS, HIERARCHIES, METHODS, SCHEDULER
from hierarchy.jobs import run_job, run_jobs, seed_pipeline, train_seed
from hierarchy.limits import possible_components
from hierarchy.milestones import (
    MILESTONE_SCORES,
    MILESTONES,
    REWARD_BITS,
    format_table3,
    median_milestone_steps,
    milestone_index,
    reward_counts,
    table3,
)
from hierarchy.pipeline import (
    EVALUATED,
    PRECISIONED,
    THREADED,
    Pipeline,
    cap_provenance,
    cap_quantiles,
    ensure_method,
    hierarchy_maker,
    method_definition,
    method_tag,
    planned_env_frames,
)
from hierarchy.play import evaluate
from hierarchy.stats import bootstrap_ci, format_summary, interquartile_mean, summarize


def _milestone(*step_rewards: float) -> tuple[str, int]:
    counts = (
        reward_counts(np.array(step_rewards, dtype=np.float32)).reshape(-1, len(REWARD_BITS)).sum(0)
    )
    return MILESTONES[int(milestone_index(counts))][1], int(counts @ REWARD_BITS)


def test_milestone_scores_are_the_papers_column():
    assert MILESTONE_SCORES.tolist() == [0, 1, 3, 7, 11, 19, 35, 67, 99, 163, 291, 547, 1571]


def test_milestones_from_sparse_rewards():
    assert _milestone() == ("none", 0)
    assert _milestone(0, 0) == ("none", 0)
    assert _milestone(1, 0, 2) == ("planks", 3)
    # one 4: the stick by the paper's convention, whichever it was
    assert _milestone(1, 2, 4) == ("stick", 7)
    assert _milestone(1, 2, 4, 0, 4) == ("crafting_table", 11)
    assert _milestone(1, 2, 4, 4, 8, 16, 32) == ("stone_pickaxe", 67)
    assert _milestone(1, 2, 4, 4, 8, 16, 32, 32) == ("furnace", 99)
    assert _milestone(1, 2, 4, 4, 8, 16, 32, 32, 64) == ("iron_ore", 163)
    # Off the paper's chain: iron ore without the furnace still ends at iron ore, with its true
    # score.
    assert _milestone(1, 2, 4, 4, 8, 16, 32, 64) == ("iron_ore", 131)
    # two first-time items in one step are both read off the bits
    assert _milestone(3) == ("planks", 3)


def test_table3_arithmetic_on_the_papers_episodes():
    # The paper's Table 3 episode counts (they add up to 199, not the 200 evaluated; its rates use
    # 200).
    ending = [72, 11, 15, 3, 6, 20, 9, 2, 47, 14, 0, 0, 0]
    milestones = np.repeat(np.arange(len(ending)), ending)
    scores = MILESTONE_SCORES[milestones]
    table = table3(milestones, scores, paper=True)  # the paper's five agents
    assert [r["episodes"] for r in table["rows"]] == ending and table["episodes"] == 199
    rates = [a["rate"] for a in table["agents"]]
    # episodes at or past log, wooden pickaxe, cobblestone, stone pickaxe, iron ore
    reaching = [127, 92, 72, 63, 14]
    assert rates == pytest.approx([n / 199 for n in reaching])
    conditional = [a["conditional_rate"] for a in table["agents"]]
    assert conditional == pytest.approx([rates[0]] + [rates[i] / rates[i - 1] for i in range(1, 5)])
    assert table["mean_score"] == pytest.approx(7907 / 199)
    assert table["score_se"] == pytest.approx(scores.std(ddof=1) / np.sqrt(199))
    assert (
        table["score_distribution"]["99"] == 47 and sum(table["score_distribution"].values()) == 199
    )
    text = format_table3(table)
    assert "64.0%" not in text and "63.8%" in text and "39.73 +-" in text  # 127 / 199, 7907 / 199


def test_median_milestone_steps_count_only_the_episodes_that_got_there():
    reached_at = np.array([[0, 5, 9, -1], [0, 7, -1, -1], [0, 3, 20, -1]])
    medians = median_milestone_steps(reached_at)
    assert medians[:3] == [0.0, 5.0, 14.5] and np.isnan(medians[3])
    ending = [0, 1, 2] + [0] * (len(MILESTONES) - 3)
    milestones = np.repeat(np.arange(len(ending)), ending)
    table = table3(milestones, MILESTONE_SCORES[milestones])
    table["median_steps"] = medians + [float("nan")] * (len(MILESTONES) - 4)
    lines = format_table3(table).splitlines()
    assert lines[0].endswith("Median step")
    assert len({len(line) for line in lines[:-1]}) == 1  # every row fills every column
    assert (
        lines[2].split()[-1] == "5" and lines[3].split()[-1] == "14"
    )  # planks: 14.5 rounds to even


class _ScriptedEnvs:
    """Two envs paying sparse rewards at fixed steps: env 0 is paid a log at step 3 and planks at
    step 5 and its episode ends at step 7 (a death), env 1 a log at step 2 and runs to the limit."""

    num_envs = 2

    obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": np.zeros((2, 64))}

    def reset(self, seed=None):
        self.t = 0
        return self.obs, {}

    def step(self, action):
        self.t += 1
        paid = {3: (1, 0), 5: (2, 0), 2: (0, 1)}.get(self.t, (0, 0))
        terminated = np.array([self.t == 7, False])
        return self.obs, np.array(paid, np.float32), terminated, np.zeros(2, bool), {}

    def close(self):
        pass


class _NoOp:
    def act(self, obs, reset_mask=None, env_ids=None):
        return np.zeros((len(obs["vector"]), 64), np.float32)


def test_evaluate_times_the_milestones_and_counts_early_ends(monkeypatch):
    monkeypatch.setattr(mineworld, "make_data_vec_env", lambda *a, **k: _ScriptedEnvs())
    result = evaluate(_NoOp(), "env", {}, episodes=2, max_steps=10, seed=0)
    never = [-1] * (len(MILESTONES) - 3)
    assert result["milestone_steps"] == [[0, 3, 5, *never], [0, 2, -1, *never]]
    assert result["episode_steps"] == [7, 10] and result["ended_early"] == 1
    assert result["median_steps"][:3] == [0.0, 2.5, 5.0] and result["scores"] == [3, 1]


# The search agents the self-imitating hierarchy trains again, beside the iron search its choice
# kept.
RETRAINED = ("search_diamond",)
# The pipeline test's episode length: every method plays its few episodes to this step.
MAX_STEPS = 50
# ChopTree's and flat SQIL's SQIL on fewer, smaller gradient steps than --quick's: the pipeline's
# plumbing is under test here, not the training, and these two stages are its longest.
SMALLER_SQIL = ("--total-steps", "200", "--learning-starts", "40", "--batch-size", "16")


def test_pipeline_end_to_end_then_reuses_artifacts(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the scripts write runs/ under the working directory
    quick_flags = Pipeline.flags

    def smaller_sqil(self, component, *extra):
        flags = quick_flags(self, component, *extra)
        return flags + list(SMALLER_SQIL) if component.module == "choptree" else flags

    monkeypatch.setattr(Pipeline, "flags", smaller_sqil)
    flags = [
        "--quick",
        "--data-dir",
        str(tiny_dataset),
        "--artifacts",
        str(tmp_path / "artifacts"),
        "--episodes",
        "4",
        "--max-steps",
        str(MAX_STEPS),
        "--bootstrap-samples",
        "200",
    ]
    result = rh.main(rh.parse_args(flags + ["--compare", "--shield", "--json", "out.json"]))
    made = {s["stage"] for s in result["stages"]}
    assert {
        "discretize",
        "choptree",
        "craft_wooden",
        "digstone",
        "craft_stone",
        "random_search",
        "scheduler",
        "flat_bc",
        "flat_bc_gru",
        "flat_bc_iron",
        "craft_iron",
        "flat_sqil",
        # SEIHAI (iron search)'s classifiers, five each
        "scheduler_seven_ensemble",
        "craft_wooden_ensemble",
        "craft_stone_bc_ensemble",
        # its DigStone and ChopTree
        "search_stone",
        "search_log",
        # its shield, fitted to its own episodes on training worlds
        "record SEIHAI (iron search) (seed 1) on training worlds",
        "shield",
    } <= made
    trained = [s["stage"] for s in result["stages"] if not s["stage"].startswith("evaluate")]
    assert len(trained) == len(set(trained))  # shared artifacts (the five agents) made once
    written = json.loads((tmp_path / "out.json").read_text())
    assert set(written["summary"]) == set(METHODS) and list(written["per_seed"]) == ["1"]
    # the file says what made it: commit, command, machine, packages, data and every definition
    record = written["record"]
    assert {"commit", "command", "cpu_model", "threads", "versions"} <= set(record)
    assert record["versions"]["torch"] == torch.__version__
    assert {"obf_key", "texture_key"} <= set(record["data"])
    assert record["data"]["made_with"]["seed"] == TINY["seed"]  # the dataset's own seed
    hashes = {m: d["hash"] for m, d in record["methods"].items()}
    assert set(hashes) == set(METHODS) and len(set(hashes.values())) == len(hashes)
    for name in METHODS:
        table = written["per_seed"]["1"][name]
        assert sum(r["episodes"] for r in table["rows"]) == table["episodes"] == 4
        assert sum(table["score_distribution"].values()) == 4
        assert table["seed"] == seihai.EVAL_WORLDS["tuning"]  # the default evaluation worlds
        milestones, scores = np.array(table["milestones"]), np.array(table["scores"])
        # Every episode's milestone needs at least the rewards of its item and is no further than
        # its score.
        assert np.all(
            MILESTONE_SCORES[milestones] <= np.maximum(scores, MILESTONE_SCORES[milestones])
        )
        assert np.all((milestones == 0) == (scores == 0))
        rates = [a["rate"] for a in table["agents"]]
        assert all(a >= b for a, b in zip(rates, rates[1:]))
        # the clock: an episode reached every milestone up to its furthest, in order, in time
        reached = np.array(table["milestone_steps"])
        assert reached.shape == (4, len(MILESTONES))
        assert np.array_equal(reached >= 0, np.arange(len(MILESTONES)) <= milestones[:, None])
        assert np.all(np.diff(np.where(reached < 0, MAX_STEPS + 1, reached), axis=1) >= 0)
        steps = np.array(table["episode_steps"])
        assert np.all(reached.max(axis=1) <= steps) and steps.max() <= MAX_STEPS
        diamond = MILESTONES.index(("SearchDiamond", "diamond"))
        assert table["ended_early"] == int(((steps < MAX_STEPS) & (milestones < diamond)).sum())
        summary = written["summary"][name]
        assert summary["seed_means"] == [pytest.approx(np.mean(scores))]
        assert summary["ci95"][0] <= summary["mean"] <= summary["ci95"][1]
    # the chosen iron search: both candidates played on training worlds, the higher kept, and the
    # kept one's play on the evaluation worlds is that candidate's own (same artifacts, seeded)
    chosen = written["per_seed"]["1"]["SEIHAI (extended, chosen iron)"]
    means = chosen["choice"]["mean_scores"]
    assert len(means) == 2 and chosen["choice"]["chosen"] == int(np.argmax(means))
    played = ("SEIHAI (extended)", "SEIHAI (extended, colour iron)")[chosen["choice"]["chosen"]]
    assert chosen["scores"] == written["per_seed"]["1"][played]["scores"]
    # 8 episodes (--quick) of at most MAX_STEPS steps per candidate
    assert 0 < chosen["env_frames"]["choice"] == chosen["env_frames"]["total"] <= 2 * 8 * MAX_STEPS
    # self-imitation: the held count's hierarchy (its choice made) recorded on training worlds, then
    # its iron and diamond searches trained again on the demos and those episodes
    held = "SEIHAI (extended, chosen iron, ore count held, stone returns)"
    own = written["per_seed"]["1"][f"{held[:-1]}, self-imitation)"]
    assert f"record {held} (seed 1) on training worlds for self-imitation" in made
    retrained = {f"{agent}_own_{seihai.hash_strings([held])[:8]}" for agent in RETRAINED}
    iron = ("search_iron", "search_iron_colour")[written["per_seed"]["1"][held]["choice"]["chosen"]]
    assert retrained | {f"{iron}_own_{seihai.hash_strings([held])[:8]}"} <= made
    assert 0 < own["env_frames"]["own_episodes"] <= 8 * MAX_STEPS  # --quick: 8 episodes
    assert own["env_frames"]["choice"] == written["per_seed"]["1"][held]["env_frames"]["choice"]
    # a second round: the first round's hierarchy recorded on the next 8 training worlds, the same
    # searches trained again on the demos and both rounds' episodes
    first, tags = f"{held[:-1]}, self-imitation)", [seihai.hash_strings([held])[:8]]
    tags.append(seihai.hash_strings([first])[:8])
    second = written["per_seed"]["1"][f"{first[:-1]}, 2 rounds)"]
    assert f"record {first} (seed 1) on training worlds for self-imitation" in made
    assert {f"{agent}_own_{tags[0]}_own_{tags[1]}" for agent in (*RETRAINED, iron)} <= made
    rounds = [
        json.loads((tmp_path / "artifacts" / f"own_episodes_{t}.json").read_text()) for t in tags
    ]
    assert rounds[1]["worlds"] == rounds[0]["worlds"] + 8
    assert second["env_frames"]["own_episodes"] == own["env_frames"]["own_episodes"]
    assert 0 < second["env_frames"]["own_episodes (round 2)"] <= 8 * MAX_STEPS
    # the first round's searches again, from the same own episodes (recorded once: the stages are
    # unique), each learning only from the episodes that finished its phase
    finished = written["per_seed"]["1"][f"{first[:-1]}, finished phases)"]
    assert {f"{agent}_own_{tags[0]}_self_data_finished" for agent in (*RETRAINED, iron)} <= made
    assert finished["env_frames"]["own_episodes"] == own["env_frames"]["own_episodes"]
    # the fine-tuned SearchDiamond: the held count's SearchDiamond steps recorded on the same 8
    # training worlds, then finetune_search.py from its search_diamond.pt
    tuned = written["per_seed"]["1"][f"{held[:-1]}, diamond fine-tuned)"]
    assert {f"record {held} (seed 1) on training worlds: its SearchDiamond steps"} <= made
    assert "finetune_search_diamond" in made
    assert 0 < tuned["env_frames"]["finetune_search_diamond"] <= 8 * MAX_STEPS
    assert tuned["env_frames"]["choice"] == written["per_seed"]["1"][held]["env_frames"]["choice"]
    # and the iron search too: the held count's iron-search steps, recorded apart; the same
    # fine-tuned SearchDiamond (one stage)
    both = written["per_seed"]["1"][f"{held[:-1]}, iron and diamond fine-tuned)"]
    assert {f"record {held} (seed 1) on training worlds: its RandomSearch steps"} <= made
    assert "finetune_random_search" in made
    assert 0 < both["env_frames"]["finetune_random_search"] <= 8 * MAX_STEPS
    assert (
        both["env_frames"]["finetune_search_diamond"]
        == tuned["env_frames"]["finetune_search_diamond"]
    )
    # a second round: the fine-tuned hierarchy's own steps of both searches, recorded in one play
    # on the next 8 training worlds, and each fine-tuned search fine-tuned again from its weights
    iron_ft = f"{held[:-1]}, iron and diamond fine-tuned)"
    second_ft = written["per_seed"]["1"][f"{iron_ft[:-1]}, 2 rounds)"]
    assert {
        f"record {iron_ft} (seed 1) on training worlds: its RandomSearch and SearchDiamond steps",
        "finetune_random_search_round2",
        "finetune_search_diamond_round2",
    } <= made
    first_worlds, second_worlds = (
        finetune_search.load_rollouts(path, meta_only=True)[1]["worlds"]
        for path in (
            tmp_path / "artifacts" / f"search_diamond_rollouts_{method_tag(held)}.npz",
            tmp_path
            / "artifacts"
            / f"search_diamond_finetuned_{method_tag(held)}_rollouts_{method_tag(iron_ft)}.npz",
        )
    )
    assert second_worlds == first_worlds + 8
    round_two = seihai.load_artifact(
        tmp_path
        / "artifacts"
        / f"search_diamond_finetuned_{method_tag(held)}_finetuned_{method_tag(iron_ft)}.pt"
    )[1]
    round_one = seihai.load_artifact(
        tmp_path / "artifacts" / f"search_diamond_finetuned_{method_tag(held)}.pt"
    )[1]
    # it starts from the first round's agent, and acts at the cloned agent's temperature
    assert round_two["init_fingerprint"] == seihai.hash_strings(
        [json.dumps(round_one, sort_keys=True, default=str)]
    )
    assert round_two["temperature"] == round_one["temperature"]
    assert round_two["init_flags"] == round_one["init_flags"]
    for stage in ("finetune_random_search", "finetune_search_diamond"):
        assert second_ft["env_frames"][stage] == both["env_frames"][stage]
    assert 0 < second_ft["env_frames"]["finetune_random_search_round2"] <= 8 * MAX_STEPS
    assert second_ft["env_frames"]["finetune_search_diamond_round2"] == 0  # the same play
    # each stage that played env frames in training is planned (the --frame-budget check) to play
    # at least as many, the SQIL stages exactly as many
    args = rh.parse_args(flags + ["--compare", "--shield"])
    for name in METHODS:
        used = {k: v for k, v in written["per_seed"]["1"][name]["env_frames"].items() if v}
        used.pop("total", None)
        planned = planned_env_frames(seed_pipeline(args, 1), args, name)
        assert set(used) <= set(planned) <= set(written["per_seed"]["1"][name]["env_frames"])
        assert all(used.get(stage, 0) <= frames for stage, frames in planned.items())
        assert all(used[s] == planned[s] for s in ("choptree", "flat_sqil") if s in used)
    seihai_frames = written["per_seed"]["1"]["SEIHAI"]["env_frames"]
    # every agent of SEIHAI (iron search) learns offline (its ChopTree is search_ore's);
    # its env frames are its shield's rollouts, 8 episodes (--quick) of at most MAX_STEPS steps
    iron_search = written["per_seed"]["1"]["SEIHAI (iron search)"]
    iron_search_frames = iron_search["env_frames"]
    assert "search_log" in iron_search_frames and "choptree" not in iron_search_frames
    assert 0 < iron_search_frames["total"] == iron_search_frames["shield"] <= 8 * MAX_STEPS
    assert 0 <= iron_search["shield_replaced"] <= iron_search["env_steps"]
    assert seihai_frames["total"] == seihai_frames["choptree"] > 0
    # The same --total-steps budget; each stage rounds it up to whole batched steps of 8 envs.
    assert written["per_seed"]["1"]["flat SQIL"]["env_frames"]["total"] == pytest.approx(
        seihai_frames["choptree"], abs=8
    )
    # flat BC (iron) acts over the flat set and craft_iron.py's smelting and crafting actions
    flat_sets = {
        name: len(flat_bc.load_policy(str(tmp_path / "artifacts" / f"{name}.pt")).actions)
        for name in ("flat_bc", "flat_bc_iron")
    }
    iron_actions = len(
        craft_iron.load_policy(str(tmp_path / "artifacts" / "craft_iron.pt")).centroids
    )
    assert flat_sets["flat_bc_iron"] == flat_sets["flat_bc"] + iron_actions
    seihai_steps = written["per_seed"]["1"]["SEIHAI"]
    assert sum(seihai_steps["agent_steps"].values()) == seihai_steps["env_steps"] > 0
    # an agent acts in at most one call a batched step and a row, and in some call if it had rows
    calls, steps = seihai_steps["agent_calls"], seihai_steps["agent_steps"]
    assert all(
        min(1, steps[p]) <= calls[p] <= min(steps[p], seihai_steps["batched_steps"]) for p in steps
    )

    # videos need the optional requirements-viz.txt
    filming = importlib.util.find_spec("PIL") is not None
    again = rh.main(rh.parse_args(flags + ["--capture-video"] * filming))
    assert [s["stage"] for s in again["stages"]] == ["evaluate SEIHAI (seed 1)"] + [
        "film SEIHAI (seed 1)"
    ] * filming
    again_seihai = again["per_seed"]["1"]["SEIHAI"]
    # seeded, filmed or not
    assert again_seihai["scores"] == written["per_seed"]["1"]["SEIHAI"]["scores"]
    # the shield's rollouts and fit are reused as they are, and the shielded play is seeded
    shielded = rh.main(rh.parse_args(flags + ["--methods", "SEIHAI (iron search)", "--shield"]))
    assert [s["stage"] for s in shielded["stages"]] == ["evaluate SEIHAI (iron search) (seed 1)"]
    assert shielded["per_seed"]["1"]["SEIHAI (iron search)"]["scores"] == iron_search["scores"]
    # the choice is read back, not played again
    again_chosen = rh.main(rh.parse_args(flags + ["--methods", "SEIHAI (extended, chosen iron)"]))
    assert [s["stage"] for s in again_chosen["stages"]] == [
        "evaluate SEIHAI (extended, chosen iron) (seed 1)"
    ]
    assert (
        again_chosen["per_seed"]["1"]["SEIHAI (extended, chosen iron)"]["scores"]
        == (chosen["scores"])
    )
    # from nothing the iron and diamond fine-tuned hierarchy records both searches' steps in one
    # play: the same rows as the two plays above, so the agents fine-tuned again on them play the
    # same episodes; its frames count once
    for rollouts in (tmp_path / "artifacts").glob(f"search_*_rollouts_{method_tag(held)}.npz"):
        rollouts.unlink()
    one_play = rh.main(rh.parse_args(flags + ["--methods", iron_ft]))
    assert [s["stage"] for s in one_play["stages"]] == [
        f"record {held} (seed 1) on training worlds: its RandomSearch and SearchDiamond steps",
        "finetune_random_search",
        "finetune_search_diamond",
        f"evaluate {iron_ft} (seed 1)",
    ]
    frames = one_play["per_seed"]["1"][iron_ft]["env_frames"]
    assert one_play["per_seed"]["1"][iron_ft]["scores"] == both["scores"]
    assert frames["finetune_random_search"] == both["env_frames"]["finetune_random_search"]
    assert frames["finetune_search_diamond"] == 0
    assert (
        frames["total"]
        == both["env_frames"]["total"] - tuned["env_frames"]["finetune_search_diamond"]
    )
    # without --shield (the default) it plays its unshielded composition, on no env frames
    plain = rh.main(rh.parse_args(flags + ["--methods", "SEIHAI (iron search)"]))
    assert plain["per_seed"]["1"]["SEIHAI (iron search)"]["env_frames"]["total"] == 0
    # the extended hierarchy's CraftWoodenPickaxe takes each craft at most as often as a demo
    extended_args = rh.parse_args(flags + ["--methods", "SEIHAI (extended)"])
    pipeline = seed_pipeline(extended_args, 1)
    codebooks = pipeline.codebooks()
    spec = HIERARCHIES["SEIHAI (extended)"]
    metas = ensure_method(pipeline, extended_args, "SEIHAI (extended)", codebooks)
    agents = hierarchy_maker(
        pipeline, extended_args, spec, codebooks, metas[spec.scheduler.name]
    )().agents
    capped = {
        phase: agent.greedy_choice.caps
        for phase, agent in enumerate(agents)
        if getattr(getattr(agent, "greedy_choice", None), "caps", None) is not None
    }
    assert list(capped) == [seihai.CRAFT_WOODEN]
    assert len(capped[seihai.CRAFT_WOODEN]) == len(agents[seihai.CRAFT_WOODEN].centroids)
    if filming:
        frames = [v["frames"] for v in again_seihai["videos"]]
        assert frames == [MAX_STEPS + 1] * 3  # every step and the start
        videos = (
            tmp_path / "videos" / seed_pipeline(rh.parse_args(flags), 1).run_prefix / "hierarchy"
        )
        assert all(
            Path(v["path"]).resolve().parent == videos and Path(v["strip"]).exists()
            for v in again_seihai["videos"]
        )
        # film_hierarchy.py films the same artifacts from a phase's start, without the pipeline.
        filmed = film_hierarchy.main(
            film_hierarchy.parse_args(
                [
                    "--artifacts",
                    str(tmp_path / "artifacts"),
                    "--episodes",
                    "1",
                    "--max-steps",
                    "5",
                    "--start",
                    "log=5",
                    "--out",
                    "from_logs",
                ]
            )
        )
        assert filmed[0]["frames"] == 6 and Path(filmed[0]["path"]).parent == Path("from_logs")


def test_interquartile_mean_trims_a_quarter_from_each_end():
    # mean of 2..5
    assert interquartile_mean(np.array([0, 1, 2, 3, 4, 5, 6, 100])) == pytest.approx(3.5)
    assert interquartile_mean(np.array([7.0])) == 7.0


def test_two_level_bootstrap_holds_the_seed_to_seed_spread():
    rng = np.random.default_rng(0)
    # Three seeds whose episodes agree within a seed but not across seeds: the interval must span
    # the seeds.
    per_seed = [np.full(100, 10.0), np.full(100, 20.0), np.full(100, 30.0)]
    low, high = bootstrap_ci(per_seed, np.mean, 2000, rng)
    assert low < 15 and high > 25
    # One seed of identical episodes: nothing varies.
    assert bootstrap_ci([np.full(50, 4.0)], np.mean, 100, rng) == (4.0, 4.0)


def test_bootstrap_scores_every_resample_in_one_call_as_each_alone():
    groups = [np.random.default_rng(s).gamma(2.0, 50.0, size=200) for s in (1, 2)]
    shapes = []

    def counted_iqm(scores, axis=None):
        shapes.append(np.shape(scores))
        return interquartile_mean(scores, axis)

    def iqm_row_by_row(scores, axis=None):
        if axis is None:
            return interquartile_mean(scores)
        return np.array([interquartile_mean(row) for row in scores])

    together = bootstrap_ci(groups, counted_iqm, 500, np.random.default_rng(4))
    assert shapes == [(500, 400)]  # one call, a resample per row
    assert bootstrap_ci(groups, iqm_row_by_row, 500, np.random.default_rng(4)) == together


def test_one_seed_bootstrap_is_scipys_percentile_bootstrap():
    # With one training seed the two-level bootstrap is the ordinary one: scipy.stats.bootstrap's
    # percentile interval, within its Monte Carlo error, for the mean and the IQM alike.
    scores = np.random.default_rng(3).gamma(2.0, 50.0, size=200)
    for statistic in (np.mean, interquartile_mean):
        ours = bootstrap_ci([scores], statistic, 4000, np.random.default_rng(0))
        scipys = scipy.stats.bootstrap(
            (scores,),
            statistic,
            n_resamples=4000,
            method="percentile",
            vectorized=False,
            random_state=np.random.default_rng(1),
        ).confidence_interval
        width = scipys.high - scipys.low
        assert ours == pytest.approx((scipys.low, scipys.high), abs=0.05 * width)


def test_summary_of_two_seeds():
    def result(scores):
        milestones = milestone_index(
            np.stack([reward_counts(np.array([s], np.float32))[0] for s in scores])
        )
        return {
            **table3(milestones, np.array(scores)),
            "scores": scores,
            "milestones": milestones.tolist(),
            "env_frames": {"total": 5},
        }

    per_seed = {
        1: {"SEIHAI": result([0, 1, 3]), "random": result([0, 0, 1])},
        2: {"SEIHAI": result([1, 1, 1]), "random": result([0, 0, 0])},
    }
    summary = summarize(per_seed, samples=500)
    assert list(summary) == ["random", "SEIHAI"]  # METHODS' order
    assert summary["SEIHAI"]["seed_means"] == [pytest.approx(4 / 3), 1.0]
    assert summary["SEIHAI"]["mean"] == pytest.approx((4 / 3 + 1) / 2)
    assert summary["SEIHAI"]["rates"]["log"] == pytest.approx((2 / 3 + 1) / 2)
    assert summary["random"]["episodes"] == 6 and summary["random"]["env_frames"] == 5
    assert "SEIHAI" in format_summary(summary, [1, 2])


def test_minerl_env_id_never_writes_a_dataset(tmp_path):
    args = rh.parse_args(
        [
            "--env-id",
            "MineRLObtainDiamondVectorObf-v0",
            "--data-dir",
            str(tmp_path / "minerl"),
            "--artifacts",
            str(tmp_path / "artifacts"),
        ]
    )
    with pytest.raises(FileNotFoundError, match="no MineRL dataset"):
        rh.main(args)
    assert not (tmp_path / "minerl").exists()
    choptree_flags = dict(zip(AGENTS[0].minerl_flags[::2], AGENTS[0].minerl_flags[1::2]))
    assert choptree_flags == {
        "--treechop-env-id": "MineRLTreechopVectorObf-v0",
        "--env-id": "MineRLObtainDiamondDenseVectorObf-v0",
    }
    assert all(c.minerl_flags == ("--eval-episodes", "0") for c in (*AGENTS[1:], SCHEDULER))


def test_a_method_that_could_pass_the_frame_budget_is_refused_before_anything_is_made(tmp_path):
    held = "SEIHAI (extended, chosen iron, ore count held, stone returns)"
    flags = ["--data-dir", str(tmp_path / "data"), "--artifacts", str(tmp_path / "artifacts")]
    flags += ["--methods", "SEIHAI", held, f"{held[:-1]}, self-imitation)"]
    # ChopTree's 100,000 SQIL frames, the choice's two 100-episode plays of at most 6000 steps; with
    # 1000 own episodes self-imitation could play 7,200,000 frames, within the default budget
    args = rh.parse_args([*flags, "--own-episodes", "1000"])
    pipeline = seed_pipeline(args, 1)
    assert sum(planned_env_frames(pipeline, args, "SEIHAI").values()) == 100_000
    assert planned_env_frames(pipeline, args, held) == {"choice": 2 * 100 * 6000}
    with pytest.raises(
        ValueError, match=r"--frame-budget 7,000,000: .*self-imitation\) \(7,200,000"
    ):
        rh.main(rh.parse_args([*flags, "--own-episodes", "1000", "--frame-budget", "7000000"]))
    assert not (tmp_path / "data").exists() and not (tmp_path / "artifacts").exists()


def test_jobs_run_as_ray_tasks(tiny_dataset, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.chdir(tmp_path)
    args = rh.parse_args(
        [
            "--quick",
            "--data-dir",
            str(tiny_dataset),
            "--artifacts",
            "artifacts",
            "--seeds",
            "1",
            "2",
            "--episodes",
            "2",
            "--max-steps",
            "20",
            "--ray-address",
            "local",
            "--threads",
            "1",
        ]
    )
    for seed in args.seeds:
        seed_pipeline(args, seed).codebooks()  # what main does before it hands out the jobs
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        results = run_jobs(args, run_job, [(1, "random"), (2, "random")])
    finally:
        ray.shutdown()
    assert [r["training_seed"] for r in results] == [1, 2]
    assert all(r["episodes"] == 2 and len(r["scores"]) == 2 for r in results)
    args.ray_address = None  # the same jobs in this process: seeded, so the same episodes
    assert [r["scores"] for r in run_jobs(args, run_job, [(1, "random"), (2, "random")])] == [
        r["scores"] for r in results
    ]


def test_each_seed_is_trained_in_one_job_before_any_evaluation(monkeypatch, tmp_path):
    """Two --workers must never train the same artifact at once (every hierarchy of a seed shares
    its ChopTree, 15 minutes of training): main hands out one training job per seed, for all the
    methods, and only then the (seed, method) evaluations."""
    calls = []

    def record(args, function, jobs):
        calls.append((function, jobs))
        if function is train_seed:
            return [[] for _ in jobs]
        table = table3(np.zeros(1, dtype=np.int64), np.zeros(1))
        played = {"stages": [], "agent_steps": {}, "env_frames": {}, "ended_early": 0}
        return [{**table, **played} for _ in jobs]

    monkeypatch.setattr(rh, "run_jobs", record)
    monkeypatch.setattr(Pipeline, "ensure_dataset", lambda self: None)
    monkeypatch.setattr(
        Pipeline, "codebooks", lambda self: SimpleNamespace(meta={"env_kwargs": {}})
    )
    monkeypatch.setattr(rh, "summarize", lambda per_seed, samples: {})
    monkeypatch.setattr(rh, "format_summary", lambda summary, seeds: "")
    methods = ["SEIHAI (gated)", "random"]
    args = rh.parse_args(
        ["--artifacts", str(tmp_path), "--seeds", "1", "2", "--workers", "2", "--methods", *methods]
    )
    rh.main(args)
    (train, train_jobs), (evaluate, evaluate_jobs) = calls
    assert train is train_seed and [seed for seed, _ in train_jobs] == [1, 2]
    assert all(set(wanted) == set(methods) for _, wanted in train_jobs)
    assert evaluate is run_job and sorted(evaluate_jobs) == sorted(
        (seed, m) for seed in (1, 2) for m in methods
    )


@pytest.mark.parametrize(
    "name, value, parsed, takers",
    [("threads", "1", 1, THREADED), ("precision", "float32", "float32", PRECISIONED)],
)
def test_a_pipeline_flag_reaches_every_script_that_takes_it(name, value, parsed, takers):
    """--workers N jobs of --threads T must not each train at the scripts' default threads
    (oversubscribed cores stall torch), and --precision float32 must reach every script that has
    it; every script in THREADED (PRECISIONED) has the flag, and the others do not."""
    pipeline = seed_pipeline(rh.parse_args([f"--{name}", value]), seed=1)
    for component in (*AGENTS, SCHEDULER, CODEBOOKS, *BASELINES.values()):
        flags = pipeline.flags(component)
        takes = hasattr(component.script.parse_args([]), name)
        assert (component.module in takers) == takes, component.module
        if takes:
            assert (
                flags[flags.index(f"--{name}") + 1] == value
                and getattr(component.script.parse_args(flags), name) == parsed
            )


def test_methods_evaluates_only_those_and_needs_no_seihai(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    flags = [
        "--quick",
        "--data-dir",
        str(tiny_dataset),
        "--artifacts",
        str(tmp_path / "artifacts"),
        "--episodes",
        "2",
    ]
    result = rh.main(
        rh.parse_args([*flags, "--max-steps", "20", "--methods", "random", "--seeds", "1", "2"])
    )
    assert set(result["summary"]) == {"random"} and set(result["per_seed"]) == {"1", "2"}
    assert all(set(per) == {"random"} for per in result["per_seed"].values())
    # nothing else was trained
    assert not (tmp_path / "artifacts" / "seed1" / "choptree.pt").exists()


def test_a_pipeline_skips_each_scripts_own_evaluation_unless_asked(
    tiny_dataset, tiny_codebooks, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    # every component a pipeline can make (retrained and fine-tuned agents too) but the codebooks
    components = {c.artifact: c for c in possible_components().values() if c is not CODEBOOKS}
    evaluating = {
        c.module for c in components.values() if hasattr(c.script.parse_args([]), "eval_episodes")
    }
    assert evaluating == set(EVALUATED)  # no script with an evaluation is left out
    weights = {}
    for evals in (False, True):
        artifacts = tmp_path / f"evals_{evals}"
        artifacts.mkdir()
        codebooks_in(artifacts, tiny_codebooks)
        pipeline = Pipeline(
            tiny_dataset, artifacts, quick=False, device="cpu", component_evals=evals
        )
        for component in components.values():
            args = component.script.parse_args(pipeline.flags(component))
            default = component.script.parse_args(list(component.flags)).eval_episodes
            assert args.eval_episodes == (default if evals else 0), component.artifact
        # the artifact is saved before the script evaluates it: the same weights either way
        craft_wooden = AGENTS[seihai.CRAFT_WOODEN]
        metrics = pipeline.run_script(craft_wooden, "--epochs", "2", "--eval-max-steps", "20")
        assert ("eval" in metrics) == evals
        weights[evals] = seihai.load_artifact(artifacts / craft_wooden.artifact)[0]["model"]
    assert weights[False].keys() == weights[True].keys()
    for name, tensor in weights[False].items():
        assert torch.equal(tensor, weights[True][name]), name


def test_a_choice_is_among_the_hierarchy_and_one_candidate_per_alternative():
    spec = HIERARCHIES["SEIHAI (extended, chosen iron)"]
    grey, colour = spec.candidates()
    assert grey.agents == HIERARCHIES["SEIHAI (extended)"].agents
    assert colour.agents == HIERARCHIES["SEIHAI (extended, colour iron)"].agents
    assert grey.alternatives == colour.alternatives == ()
    # the rules are the extended hierarchy's in both
    assert dataclasses.replace(grey, films="x") == dataclasses.replace(
        HIERARCHIES["SEIHAI (extended)"], films="x"
    )
    # fields a hierarchy leaves empty stay out of its definition (and its hash)
    assert "alternatives" in repr(spec) and "alternatives" not in repr(grey)
    assert "stall_returns" not in repr(grey)


def test_a_phase_cap_quantile_overrides_the_craft_cap_quantile_in_that_phase_only():
    spec = HIERARCHIES["SEIHAI (extended, chosen iron, ore count held, stone returns)"]
    assert spec.capped == (seihai.CRAFT_WOODEN, seihai.CRAFT_STONE)
    default = rh.parse_args([])
    assert cap_quantiles(default, spec) == {seihai.CRAFT_WOODEN: 0.99, seihai.CRAFT_STONE: 1.0}
    assert cap_provenance(default, spec) == [0.99, 1.0]
    uniform = rh.parse_args(["--phase-cap-quantile"])  # none named: every phase takes the flag
    assert cap_quantiles(uniform, spec) == {seihai.CRAFT_WOODEN: 1.0, seihai.CRAFT_STONE: 1.0}
    assert cap_provenance(uniform, spec) == [1.0]  # one number while every phase takes the flag
    assert method_definition("SEIHAI (extended)", uniform) != method_definition(
        "SEIHAI (extended)", default
    )
    for bad in ("DigStone=0.9", "CraftWoodenPickaxe=1.5", "CraftWoodenPickaxe"):
        with pytest.raises(SystemExit):
            rh.parse_args(["--phase-cap-quantile", bad])
