"""sweep_keys.py: the key lists, the resumable (key, seed) jobs and the robustness table."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import sweep_keys

# Fewer resamples than the default: the intervals' checks hold, at a tenth of the time.
RESAMPLES = ["--bootstrap-samples", "200"]


def test_the_drawn_triples_follow_the_stated_rule():
    drawn = sweep_keys.draw_keys(5, 3, "x")
    again = sweep_keys.draw_keys(5, 3, "x")
    assert drawn == again and [k.name for k in drawn] == ["x-1", "x-2", "x-3"]
    rng = np.random.default_rng(5)
    obf, texture, dataset = rng.integers(1, 2**31, size=3)
    first = drawn[0]
    assert (first.obf_key, first.texture_key, first.dataset_seed) == (obf, texture, dataset)
    assert drawn[0].worlds == rng.integers(*sweep_keys.DRAWN_WORLDS)
    # the development list: eight triples, the default and the other key among them, every one
    # with worlds of its own and apart from the training worlds
    keys = sweep_keys.DEV_KEYS
    assert len(keys) >= 8 and len({k.name for k in keys}) == len(keys)
    triples = [(k.obf_key, k.texture_key, k.dataset_seed) for k in keys]
    assert triples[0] == (0, 0, 0) and triples[1] == (5, 3, 7)
    starts = sorted(k.worlds for k in keys)
    assert all(b - a >= 1000 for a, b in zip(starts, starts[1:]))


def test_the_wide_list_is_the_development_list_then_the_next_draws_of_its_rule():
    wide = sweep_keys.key_list(sweep_keys.parse_args(["--keys", "wide"]))
    drawn = sweep_keys.draw_keys(sweep_keys.DEVELOPMENT_DRAW_SEED, 14, "dev")
    assert wide[: len(sweep_keys.DEV_KEYS)] == list(sweep_keys.DEV_KEYS)
    assert wide[len(sweep_keys.DEV_KEYS) :] == drawn[6:] and wide[-1].name == "dev-14"
    assert len({(k.obf_key, k.worlds) for k in wide}) == len(wide) == 16
    only = sweep_keys.parse_args(["--keys", "wide", "--only", "dev-7", "default"])
    assert [k.name for k in sweep_keys.key_list(only)] == ["default", "dev-7"]


def test_the_report_keys_are_fresh_and_refuse_the_development_seed():
    report = sweep_keys.report_keys(20261221)
    assert len(report) == sweep_keys.REPORT_KEYS

    def triples(keys):
        return {(k.obf_key, k.texture_key, k.dataset_seed) for k in keys}

    assert not triples(sweep_keys.DEV_KEYS) & triples(report)
    with pytest.raises(ValueError, match="development"):
        sweep_keys.report_keys(sweep_keys.DEVELOPMENT_DRAW_SEED)
    with pytest.raises(SystemExit):
        sweep_keys.parse_args(["--keys", "report"])  # needs --report-seed


def _result(method_scores: dict[str, list[float]], seed: int) -> dict:
    per_method = {
        method: {"scores": scores, "milestones": [12 if s > 100 else 5 for s in scores]}
        for method, scores in method_scores.items()
    }
    return {
        "per_seed": {str(seed): per_method},
        "eval_seed": 1000,
        "episodes": len(next(iter(method_scores.values()))),
        "max_steps": 6000,
    }


def test_jobs_run_once_and_the_table_finds_the_collapsed_run(tmp_path, monkeypatch):
    keys = sweep_keys.draw_keys(3, 3, "t")
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default, *keys))
    monkeypatch.setattr(sweep_keys, "ensure_dataset", lambda key, out, workers: out / key.name)
    ran = []

    def fake_job(command, result):
        key, seed = result.parent.name, int(result.stem.split("seed")[1])
        ran.append((key, seed))
        good = [300.0, 200.0, 100.0, 0.0] if key != "t-2" or seed != 2 else [11.0] * 4
        result.parent.mkdir(parents=True, exist_ok=True)
        result.write_text(
            json.dumps(_result({"SEIHAI (extended)": good, "SEIHAI": [75.0] * 4}, seed))
        )
        return result, 1.0, 0

    monkeypatch.setattr(sweep_keys, "run_job", fake_job)
    argv = ["--out", str(tmp_path), "--methods", "SEIHAI (extended)", "SEIHAI", "--seeds", "1", "2"]
    argv += RESAMPLES
    args = sweep_keys.parse_args(argv + ["--workers", "1"])
    table = sweep_keys.main(args)
    assert sorted(ran) == sorted((k, s) for k in ["default", "t-1", "t-2", "t-3"] for s in (1, 2))
    extended = table["SEIHAI (extended)"]
    assert extended["collapsed"] == 1
    assert extended["worst"] == {"key": "t-2", "seed": 2, "mean": 11.0}
    collapsed = [r for r in extended["runs"] if r["collapsed"]]
    assert collapsed[0]["paired"][0] == 11.0 - 75.0 and extended["below_paired"] == 1
    assert extended["paired_runs"] == 8
    headline = extended["headline"]
    assert headline["mean"] == pytest.approx((150.0 * 7 + 11.0) / 8)
    assert headline["worst_key"] == {"key": "t-2", "mean": pytest.approx((150.0 + 11.0) / 2)}
    assert headline["worst_seed"] == {"seed": 2, "mean": pytest.approx((150.0 * 3 + 11.0) / 4)}
    low, high = headline["ci95"]
    assert low < headline["mean"] < high
    assert extended["at_least_80_percent_of_default"]["diamond"] == 7
    # a second run finds every job done and runs nothing
    ran.clear()
    sweep_keys.main(sweep_keys.parse_args(argv + ["--workers", "1"]))
    assert ran == []
    # other flags are other jobs
    sweep_keys.main(sweep_keys.parse_args(argv + ["--episodes", "7"]))
    assert len(ran) == 8


def test_the_table_takes_a_replayed_method_from_the_first_results_name(tmp_path, monkeypatch):
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default,))
    (tmp_path / "default").mkdir()
    first = _result({"SEIHAI (extended)": [100.0, 200.0], "SEIHAI": [75.0, 75.0]}, 1)
    (tmp_path / "default" / "table_seed1.json").write_text(json.dumps(first))
    replayed = _result({"SEIHAI (extended)": [300.0, 200.0]}, 1)
    (tmp_path / "default" / "replay_seed1.json").write_text(json.dumps(replayed))
    argv = ["--out", str(tmp_path), "--methods", "SEIHAI (extended)", "SEIHAI", "--seeds", "1"]
    argv += RESAMPLES
    args = sweep_keys.parse_args(argv + ["--table-only", "--results-name", "replay", "table"])
    table = sweep_keys.main(args)
    run = table["SEIHAI (extended)"]["runs"][0]
    assert run["mean"] == 250.0 and run["paired"][0] == 250.0 - 75.0
    assert table["SEIHAI"]["runs"][0]["mean"] == 75.0
    # files that played other worlds cannot be paired
    replayed["episodes"] = 3
    (tmp_path / "default" / "replay_seed1.json").write_text(json.dumps(replayed))
    with pytest.raises(ValueError, match="default, seed 1: the results files played other worlds"):
        sweep_keys.main(args)


def test_a_table_without_the_default_key_has_no_default_rates_and_no_warning(tmp_path, monkeypatch):
    default, other = (sweep_keys.KeyTriple(name, 0, 0, 0, 1) for name in ("default", "t-1"))
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default, other))
    (tmp_path / "t-1").mkdir()
    first = _result({"SEIHAI (extended)": [100.0, 200.0], "SEIHAI": [75.0, 70.0]}, 1)
    (tmp_path / "t-1" / "results_seed1.json").write_text(json.dumps(first))
    argv = ["--out", str(tmp_path), "--methods", "SEIHAI (extended)", "SEIHAI", "--seeds", "1"]
    args = sweep_keys.parse_args([*argv, "--only", "t-1", "--table-only", *RESAMPLES])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean of an empty list of default-key runs
        table = sweep_keys.main(args)
    extended = table["SEIHAI (extended)"]
    assert extended["default_rates"] is None and extended["at_least_80_percent_of_default"] == {}
    assert extended["runs"][0]["paired"][0] == 77.5


def test_a_table_written_as_json_rebuilds_with_runs_held_elsewhere(tmp_path, monkeypatch):
    """--json keeps every run's episodes; --runs-from takes the (key, seed, method) runs that --out
    lacks from such a file, and the table over both is the table of the same files together."""
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default,))
    methods = ["--methods", "SEIHAI (extended)", "SEIHAI"]
    seed_runs = {
        1: {"SEIHAI (extended)": [100.0, 300.0], "SEIHAI": [75.0, 70.0]},
        2: {"SEIHAI (extended)": [20.0, 40.0], "SEIHAI": [60.0, 65.0]},
    }
    both, first, second = (tmp_path / name for name in ("both", "first", "second"))
    for out, seeds in ((both, (1, 2)), (first, (1,)), (second, (2,))):
        (out / "default").mkdir(parents=True)
        for seed in seeds:
            path = out / "default" / f"results_seed{seed}.json"
            path.write_text(json.dumps(_result(seed_runs[seed], seed)))
    table_args = ["--table-only", "--seeds", "1", "2", *methods, *RESAMPLES]
    together = sweep_keys.main(sweep_keys.parse_args(["--out", str(both), *table_args]))
    sweep_keys.main(
        sweep_keys.parse_args(
            ["--out", str(first), *table_args, "--json", str(tmp_path / "first.json")]
        )
    )
    recorded = json.loads((tmp_path / "first.json").read_text())["episodes"]
    assert {(e["seed"], e["method"]) for e in recorded} == {
        (1, "SEIHAI (extended)"),
        (1, "SEIHAI"),
    }
    rebuilt = sweep_keys.main(
        sweep_keys.parse_args(
            ["--out", str(second), *table_args, "--runs-from", str(tmp_path / "first.json")]
        )
    )
    assert rebuilt == together
    assert [r["seed"] for r in rebuilt["SEIHAI (extended)"]["runs"]] == [1, 2]
    # a file without the records says so
    (tmp_path / "old.json").write_text(json.dumps({"table": {}}))
    with pytest.raises(ValueError, match="old.json: holds no per-episode records"):
        sweep_keys.main(
            sweep_keys.parse_args(
                ["--out", str(second), *table_args, "--runs-from", str(tmp_path / "old.json")]
            )
        )


def test_the_json_records_each_runs_commit_and_definition_and_warns_of_two(
    tmp_path, monkeypatch, capsys
):
    """Each run's commit and definition hash come from its results file into --json, with one
    list of hashes per method; a method whose runs were played by two definitions is warned of."""
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default,))
    for seed, definition in ((1, "aaa"), (2, "bbb")):
        result = _result({"SEIHAI (extended)": [100.0, 300.0], "SEIHAI": [75.0, 70.0]}, seed)
        methods = {"SEIHAI (extended)": {"hash": definition}, "SEIHAI": {"hash": "ccc"}}
        result["record"] = {"commit": f"commit{seed}", "methods": methods}
        (tmp_path / "default").mkdir(exist_ok=True)
        (tmp_path / "default" / f"results_seed{seed}.json").write_text(json.dumps(result))
    argv = ["--out", str(tmp_path), "--table-only", "--seeds", "1", "2", "--json", "t.json"]
    argv += RESAMPLES
    monkeypatch.chdir(tmp_path)
    sweep_keys.main(sweep_keys.parse_args([*argv, "--methods", "SEIHAI (extended)", "SEIHAI"]))
    written = json.loads((tmp_path / "t.json").read_text())
    assert written["methods"] == {"SEIHAI (extended)": ["aaa", "bbb"], "SEIHAI": ["ccc"]}
    made = {
        (e["seed"], e["method"]): (e["commit"], e["definition_hash"]) for e in written["episodes"]
    }
    assert made[(2, "SEIHAI (extended)")] == ("commit2", "bbb")
    assert made[(1, "SEIHAI")] == ("commit1", "ccc")
    out = capsys.readouterr().out
    assert "the runs of SEIHAI (extended) were played by 2 definitions" in out
    assert "the runs of SEIHAI were" not in out


def test_the_table_says_which_candidate_each_run_kept(tmp_path, monkeypatch, capsys):
    """A hierarchy that chooses among candidates on training worlds shows, run by run, the one it
    kept and the means it chose on, in the printed table and in --json (so a near tie is seen)."""
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default,))
    result = _result({"SEIHAI (extended, chosen iron)": [300.0, 200.0], "SEIHAI": [75.0, 70.0]}, 1)
    choice = {"mean_scores": [338.31, 342.15], "chosen": 1, "candidates": [["a"], ["b"]]}
    result["per_seed"]["1"]["SEIHAI (extended, chosen iron)"]["choice"] = choice
    (tmp_path / "default").mkdir()
    (tmp_path / "default" / "results_seed1.json").write_text(json.dumps(result))
    argv = ["--out", str(tmp_path), "--table-only", "--seeds", "1", "--json", "t.json"]
    argv += RESAMPLES
    monkeypatch.chdir(tmp_path)
    table = sweep_keys.main(
        sweep_keys.parse_args(argv + ["--methods", "SEIHAI (extended, chosen iron)", "SEIHAI"])
    )
    assert table["SEIHAI (extended, chosen iron)"]["runs"][0]["choice"] == choice
    assert table["SEIHAI"]["runs"][0]["choice"] is None
    printed = capsys.readouterr().out
    assert "(kept candidate 1: 342.15 against 338.31 on training worlds)" in printed
    assert printed.count("kept candidate") == 1
    (chosen,) = [
        e for e in json.loads(Path("t.json").read_text())["episodes"] if e["method"] != "SEIHAI"
    ]
    assert chosen["choice"] == choice


def test_the_table_pairs_two_methods_over_the_runs_both_played(tmp_path, monkeypatch, capsys):
    """The choice between two methods is their mean difference over the runs both played, with an
    interval that resamples the keys, then each key's seeds; a run only one of them played is not
    paired."""
    keys = sweep_keys.draw_keys(3, 3, "t")
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default, *keys))
    up = {"default": 10.0, "t-1": 20.0, "t-2": -5.0, "t-3": 0.0}
    for key, lead in up.items():
        (tmp_path / key).mkdir()
        for seed in (1, 2):
            runs = {"SEIHAI": [100.0, 50.0]}
            if key != "t-3" or seed == 1:
                runs["SEIHAI (extended)"] = [100.0 + lead, 50.0 + lead]
            result = json.dumps(_result(runs, seed))
            (tmp_path / key / f"results_seed{seed}.json").write_text(result)
    argv = ["--out", str(tmp_path), "--table-only", "--seeds", "1", "2", *RESAMPLES]
    table = sweep_keys.main(
        sweep_keys.parse_args(argv + ["--methods", "SEIHAI (extended)", "SEIHAI"])
    )
    extended = table["SEIHAI (extended)"]
    paired = extended["paired_over_runs"]
    assert extended["paired_runs"] == 7
    assert paired["mean"] == pytest.approx((2 * 10.0 + 2 * 20.0 - 2 * 5.0) / 7)
    assert (paired["up"], paired["down"], paired["same"]) == (4, 2, 1)
    low, high = paired["ci95"]
    assert -5.0 <= low < paired["mean"] < high <= 20.0
    low, high = extended["mean_of_runs_ci95"]
    assert low < extended["mean_of_runs"] < high
    assert table["SEIHAI"]["paired_over_runs"] is None  # not paired with itself
    printed = capsys.readouterr().out
    assert "paired with SEIHAI over the 7 runs both played: +7.14 [" in printed
    assert "4 runs up, 2 down, 1 the same" in printed
    # where every run leads by the same amount the interval is that amount
    for key in up:
        for seed in (1, 2):
            path = tmp_path / key / f"results_seed{seed}.json"
            runs = {"SEIHAI": [100.0, 50.0], "SEIHAI (extended)": [103.0, 53.0]}
            path.write_text(json.dumps(_result(runs, seed)))
    table = sweep_keys.main(
        sweep_keys.parse_args(argv + ["--methods", "SEIHAI (extended)", "SEIHAI"])
    )
    assert table["SEIHAI (extended)"]["paired_over_runs"]["ci95"] == pytest.approx((3.0, 3.0))


def test_drop_rollouts_deletes_a_finished_jobs_rollouts_and_keeps_a_failed_ones(
    tmp_path, monkeypatch
):
    default = sweep_keys.KeyTriple("default", 0, 0, 0, 1)
    other = sweep_keys.KeyTriple("other", 5, 3, 7, 2)
    monkeypatch.setattr(sweep_keys, "DEV_KEYS", (default, other))
    monkeypatch.setattr(sweep_keys, "ensure_dataset", lambda key, out, workers: out / key.name)

    def fake_job(command, result):
        artifacts = Path(command[command.index("--artifacts") + 1])
        artifacts.mkdir(parents=True, exist_ok=True)
        for name in ("search_diamond_rollouts_ab12cd34.npz", "search_diamond.pt"):
            (artifacts / name).write_bytes(b"x")
        if result.parent.name == "other":  # this job fails: its files stay for a rerun
            return result, 1.0, 1
        result.write_text(json.dumps(_result({"SEIHAI": [75.0] * 4}, 1)))
        return result, 1.0, 0

    monkeypatch.setattr(sweep_keys, "run_job", fake_job)
    argv = ["--out", str(tmp_path), "--methods", "SEIHAI", "--seeds", "1", "--workers", "1"]
    sweep_keys.main(sweep_keys.parse_args(argv + RESAMPLES + ["--drop-rollouts"]))
    assert sorted(p.name for p in (tmp_path / "default" / "seed1").iterdir()) == [
        "search_diamond.pt"
    ]
    assert len(list((tmp_path / "other" / "seed1").iterdir())) == 2
