"""Development and report over many keys (paper: Experiments; the competition's retraining rule).

The MineRL competition retrained every finalist from nothing on data re-rendered with new textures
and a new obfuscation, so a method is only as good as it is on a key nobody tuned on. This tool
retrains methods from nothing on the datasets of many key triples (obfuscation key, texture key,
dataset seed), plays each on worlds of its own, and prints a robustness table per method.

    python sweep_keys.py --methods "SEIHAI (extended, chosen iron)" SEIHAI --seeds 1 2 --workers 2
    python sweep_keys.py --keys report --report-seed S --seeds 1 2 3 --episodes 200 \\
        --out sweeps/reportS  # the headline (the default --methods), once choices are frozen

``--keys dev`` (the default) is the development list DEV_KEYS: every choice is made on its table;
``--keys wide`` adds the next eight triples of its draw, for a check that needs more keys.
``--keys report`` draws three fresh triples and their worlds from ``--report-seed`` by the same
rule (draw_keys), run once after every choice is frozen. Each (key, training seed) job is one
``run_hierarchy.py`` run in a process of its own (``--workers`` at a time), writing
``<out>/<key>/results_seed<s>.json``; a job whose file exists with the same settings is not run
again, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

import seihai
from hierarchy.components import METHODS
from hierarchy.milestones import AGENT_GOALS, goal_rate
from hierarchy.robustness import format_robustness, robustness
from mineworld import cli
from mineworld.demos import write_dataset

# ------------------------------------------------------------------------------------- the keys
# A drawn triple's worlds start here or above, apart from the tuning, reporting and training ranges
DRAWN_WORLDS = (10_000_000, 2**32 - 1_000_000)
# The seed of the development list's drawn triples; a report seed must differ from it
DEVELOPMENT_DRAW_SEED = 1
REPORT_KEYS = 3


@dataclass(frozen=True)
class KeyTriple:
    """One dataset and the worlds its methods are played on: env i of an evaluation plays world
    ``worlds + i``."""

    name: str
    obf_key: int
    texture_key: int
    dataset_seed: int
    worlds: int


def draw_keys(draw_seed: int, n: int, prefix: str) -> list[KeyTriple]:
    """``n`` triples drawn from ``draw_seed``: obfuscation key, texture key and dataset seed uniform
    in [1, 2**31), then a world range uniform in DRAWN_WORLDS; named ``<prefix>-<i>``."""
    rng = np.random.default_rng(draw_seed)
    triples = []
    for i in range(1, n + 1):
        obf_key, texture_key, dataset_seed = (int(k) for k in rng.integers(1, 2**31, size=3))
        worlds = int(rng.integers(*DRAWN_WORLDS))
        triples.append(KeyTriple(f"{prefix}-{i}", obf_key, texture_key, dataset_seed, worlds))
    return triples


# The development list: the default data (played on the tuning worlds), the other key (played on
# the reporting worlds, so its layouts differ from the default's), and the draw's first six
# triples; the next eight of the same draw (dev-7 to dev-14) join them in --keys wide.
_DEV_DRAWN = draw_keys(DEVELOPMENT_DRAW_SEED, 14, "dev")
DEV_KEYS = (
    KeyTriple("default", 0, 0, 0, seihai.EVAL_WORLDS["tuning"]),
    KeyTriple("other", 5, 3, 7, seihai.EVAL_WORLDS["reporting"]),
    *_DEV_DRAWN[:6],
)
MORE_DEV_KEYS = tuple(_DEV_DRAWN[6:])


def report_keys(report_seed: int) -> list[KeyTriple]:
    """The frozen protocol's triples: REPORT_KEYS drawn from ``report_seed``."""
    if report_seed == DEVELOPMENT_DRAW_SEED:
        raise ValueError(
            f"--report-seed {report_seed} is the development list's draw seed; pick a fresh one"
        )
    return draw_keys(report_seed, REPORT_KEYS, f"report{report_seed}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    parser.add_argument(
        "--keys",
        choices=("dev", "wide", "report"),
        default="dev",
        help="dev: the development list DEV_KEYS; wide: DEV_KEYS and MORE_DEV_KEYS, sixteen; "
        "report: three triples drawn from --report-seed",
    )
    parser.add_argument(
        "--only",
        nargs="+",
        default=None,
        help="run only the keys of these names (default: every key of the list)",
    )
    parser.add_argument(
        "--report-seed",
        type=cli.seed,
        default=None,
        help="with --keys report: the seed the three triples are drawn from (never the "
        f"development draw seed, {DEVELOPMENT_DRAW_SEED})",
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=["SEIHAI (extended, chosen iron, ore count held, stone returns)", "SEIHAI"],
        help="the methods retrained and played on every key (default: the hierarchy the README "
        "puts forward and the paper's five agents)",
    )
    parser.add_argument(
        "--seeds", type=cli.seed, nargs="+", default=[1, 2], help="training seeds on every key"
    )
    parser.add_argument(
        "--episodes",
        type=cli.positive_int,
        default=100,
        help="ObtainDiamond episodes of each (key, seed, method) run",
    )
    parser.add_argument(
        "--max-steps",
        type=cli.positive_int,
        default=None,
        help="step limit of each episode (default: the env's 6000)",
    )
    parser.add_argument(
        "--hierarchy-flags",
        type=str,
        default="",
        help="more flags passed to every run_hierarchy.py run, as one string (e.g. "
        "'--gate-patience 0.9')",
    )
    parser.add_argument(
        "--out",
        type=cli.output_dir,
        default="sweeps/dev",
        help="each key's data, artifacts and results go to <out>/<key>/",
    )
    parser.add_argument(
        "--results-name",
        type=str,
        nargs="+",
        default=["results"],
        help="results of a job go to <out>/<key>/<name>_seed<s>.json: another name keeps the "
        "artifacts and plays the methods again (e.g. with other --hierarchy-flags). With several "
        "names, jobs write to the first, and the table takes each (key, seed, method) from the "
        "first name that has it (one method replayed beside the others' earlier files, on the "
        "same worlds)",
    )
    parser.add_argument(
        "--workers", type=cli.positive_int, default=2, help="(key, seed) jobs run at once"
    )
    parser.add_argument(
        "--threads", type=cli.positive_int, default=1, help="torch CPU threads of each job"
    )
    parser.add_argument(
        "--drop-rollouts",
        action="store_true",
        help="delete a finished job's rollouts files (the fine-tuned hierarchies' recorded steps, "
        "3 to 14 GB a job): its results are kept, and a later job on the same artifacts records "
        "them again",
    )
    parser.add_argument(
        "--json", type=cli.output_file, default=None, help="also write the tables as JSON here"
    )
    parser.add_argument(
        "--paired-with",
        choices=METHODS,
        default="SEIHAI",
        help="the table pairs every other method with this one on the same worlds, where both were "
        "played",
    )
    parser.add_argument(
        "--bootstrap-samples",
        type=cli.positive_int,
        default=2000,
        help="bootstrap resamples of the table's intervals over runs (the headline's and the "
        "paired ones)",
    )
    parser.add_argument(
        "--table-only",
        action="store_true",
        help="run nothing: print the table of the results already under --out",
    )
    parser.add_argument(
        "--runs-from",
        type=cli.input_file,
        nargs="+",
        default=[],
        help="also take runs from these earlier --json files (their per-episode records), for a "
        "(key, seed, method) that --out does not hold",
    )
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    if args.keys == "report" and args.report_seed is None:
        parser.error("--keys report needs --report-seed")
    return args


def key_list(args: argparse.Namespace) -> list[KeyTriple]:
    if args.keys == "report":
        keys = report_keys(args.report_seed)
    else:
        keys = [*DEV_KEYS, *(MORE_DEV_KEYS if args.keys == "wide" else ())]
    if args.only:
        unknown = sorted(set(args.only) - {k.name for k in keys})
        if unknown:
            raise ValueError(f"--only {unknown}: not in the list ({[k.name for k in keys]})")
        keys = [k for k in keys if k.name in args.only]
    return keys


# ------------------------------------------------------------------------------------- jobs
def ensure_dataset(key: KeyTriple, out: Path, workers: int) -> Path:
    """The key's dataset under ``out/<key>/data``, written or completed where parts are missing."""
    data = out / key.name / "data"
    marker = data / "sweep_keys.json"
    if marker.exists() and json.loads(marker.read_text()) == asdict(key):
        return data
    write_dataset(
        data,
        seed=key.dataset_seed,
        obf_key=key.obf_key,
        texture_key=key.texture_key,
        workers=workers,
    )
    seihai.write_json(marker, asdict(key))
    return data


def job_artifacts(args: argparse.Namespace, key: KeyTriple, seed: int) -> Path:
    """Where one (key, seed) job's artifacts go."""
    return Path(args.out) / key.name / f"seed{seed}"


def job_command(
    args: argparse.Namespace, key: KeyTriple, seed: int, data: Path, result: Path
) -> list[str]:
    """The run_hierarchy.py command line of one (key, seed) job."""
    command = [
        sys.executable,
        str(Path(__file__).resolve().parent / "run_hierarchy.py"),
        "--data-dir",
        str(data),
        "--artifacts",
        str(job_artifacts(args, key, seed)),
        "--seeds",
        str(seed),
        "--methods",
        *args.methods,
        "--eval-seed",
        str(key.worlds),
        "--episodes",
        str(args.episodes),
        "--threads",
        str(args.threads),
        "--json",
        str(result),
    ]
    if args.max_steps:
        command += ["--max-steps", str(args.max_steps)]
    return command + args.hierarchy_flags.split()


def run_job(command: list[str], result: Path) -> tuple[Path, float, int]:
    """Run one job's command with its output in ``<result>.log``; (result, seconds, exit status)."""
    start = time.time()
    with open(result.with_suffix(".log"), "w") as log:
        status = subprocess.call(command, stdout=log, stderr=subprocess.STDOUT)
    return result, time.time() - start, status


def done(result: Path, command: list[str]) -> bool:
    """Whether ``result`` holds the results of exactly this command."""
    try:
        return json.loads(result.read_text()).get("sweep_command") == command
    except (FileNotFoundError, json.JSONDecodeError):
        return False


def drop_rollouts(artifacts: Path) -> None:
    """Delete the rollouts files in a job's ``artifacts`` (hierarchy.pipeline.rollouts_file)."""
    dropped = sorted(artifacts.glob("*_rollouts_*.npz"))
    for path in dropped:
        path.unlink()
    if dropped:
        print(f"dropped {len(dropped)} rollouts files in {artifacts}", flush=True)


def run_sweep(args: argparse.Namespace, keys: list[KeyTriple]) -> None:
    out = Path(args.out)
    datasets = {}
    for key in keys:  # every key's dataset first: jobs of one key share it
        datasets[key.name] = ensure_dataset(key, out, args.workers)
    jobs = []
    for seed in args.seeds:
        for key in keys:
            result = out / key.name / f"{args.results_name[0]}_seed{seed}.json"
            command = job_command(args, key, seed, datasets[key.name], result)
            if not done(result, command):
                jobs.append((command, result, job_artifacts(args, key, seed)))
    print(f"{len(jobs)} (key, seed) jobs to run, {args.workers} at a time", flush=True)
    with (
        concurrent.futures.ThreadPoolExecutor(args.workers) as pool,
        cli.progress(len(jobs), "sweep", "job") as bar,
    ):
        futures = {
            pool.submit(run_job, command, result): (command, artifacts)
            for command, result, artifacts in jobs
        }
        for future in concurrent.futures.as_completed(futures):
            result, seconds, status = future.result()
            bar.update()
            if status != 0:
                print(f"FAILED ({status}) in {seconds:.0f}s: {result.with_suffix('.log')}")
                continue
            command, artifacts = futures[future]
            record = json.loads(result.read_text())
            record["sweep_command"] = command
            seihai.write_json(result, record)
            print(f"done in {seconds:.0f}s: {result}", flush=True)
            if args.drop_rollouts:
                drop_rollouts(artifacts)


# ------------------------------------------------------------------------------------- the table
def load_runs(args: argparse.Namespace, keys: list[KeyTriple]) -> list[dict[str, Any]]:
    """One record per (key, seed, method) result found under --out, each from the first of
    ``--results-name`` that has it. The files of one (key, seed) must have played the same worlds
    (eval seed, episodes, step limit), or their methods could not be paired."""
    runs = []
    for key in keys:
        for seed in args.seeds:
            taken: dict[str, Any] = {}
            worlds: dict[tuple[Any, ...], Path] = {}
            for name in args.results_name:
                path = Path(args.out) / key.name / f"{name}_seed{seed}.json"
                if not path.exists():
                    continue
                record = json.loads(path.read_text())
                worlds[(record["eval_seed"], record["episodes"], record["max_steps"])] = path
                made = record.get("record", {})
                for method, result in record["per_seed"][str(seed)].items():
                    definition = made.get("methods", {}).get(method, {})
                    made_by = {
                        "commit": made.get("commit"),
                        "definition_hash": definition.get("hash"),
                    }
                    taken.setdefault(method, {**result, **made_by})
            if len(worlds) > 1:
                raise ValueError(
                    f"{key.name}, seed {seed}: the results files played other worlds (eval seed, "
                    f"episodes, step limit): "
                    + "; ".join(f"{path}: {w}" for w, path in worlds.items())
                )
            runs.extend(
                run_record(key.name, seed, method, result) for method, result in taken.items()
            )
    return runs


def run_record(key: str, seed: int, method: str, result: dict[str, Any]) -> dict[str, Any]:
    """What the table needs of one (key, seed, method) result: its per-episode scores and
    milestones, each milestone's rate, its agents' steps, for a hierarchy that chooses among
    candidates its choice (None otherwise), and the commit and definition hash that made it (None
    where its file does not record them)."""
    milestones = np.asarray(result["milestones"], dtype=np.int64)
    return {
        "key": key,
        "seed": seed,
        "method": method,
        "scores": np.asarray(result["scores"], dtype=np.float64),
        "milestones": milestones,
        "rates": {goal: goal_rate(milestones, goal) for goal in AGENT_GOALS.values()},
        "agent_steps": result.get("agent_steps", {}),
        "choice": result.get("choice"),
        "commit": result.get("commit"),
        "definition_hash": result.get("definition_hash"),
    }


def runs_from_json(
    paths: list[str], keys: list[KeyTriple], seeds: list[int]
) -> list[dict[str, Any]]:
    """The runs recorded in earlier ``--json`` files (``episodes``), of these keys and seeds; a
    file written before the records were kept has none, and says so."""
    names, runs = {key.name for key in keys}, []
    for path in paths:
        recorded = json.loads(Path(path).read_text())
        if "episodes" not in recorded:
            raise ValueError(f"{path}: holds no per-episode records (a table written without them)")
        runs.extend(
            run_record(e["key"], e["seed"], e["method"], e)
            for e in recorded["episodes"]
            if e["key"] in names and e["seed"] in seeds
        )
    return runs


def merged_runs(args: argparse.Namespace, keys: list[KeyTriple]) -> list[dict[str, Any]]:
    """The runs under --out, then those of --runs-from that --out does not hold."""
    runs = load_runs(args, keys)
    held = {(r["key"], r["seed"], r["method"]) for r in runs}
    for run in runs_from_json(args.runs_from, keys, args.seeds):
        if (run["key"], run["seed"], run["method"]) not in held:
            held.add((run["key"], run["seed"], run["method"]))
            runs.append(run)
    order = {key.name: i for i, key in enumerate(keys)}
    return sorted(runs, key=lambda r: (order[r["key"]], r["seed"]))


def main(args: argparse.Namespace) -> dict[str, Any]:
    start = time.time()
    keys = key_list(args)
    for key in keys:
        print(
            f"key {key.name}: --obf-key {key.obf_key} --texture-key {key.texture_key} --seed "
            f"{key.dataset_seed}, worlds {key.worlds}+i"
        )
    if not args.table_only:
        run_sweep(args, keys)
    runs = merged_runs(args, keys)
    table = robustness(runs, args.methods, args.paired_with, samples=args.bootstrap_samples)
    print(format_robustness(table))
    # the definitions behind each method's runs: one hash, unless a name hid two compositions
    definitions = {
        method: sorted({r["definition_hash"] for r in runs if r["method"] == method} - {None})
        for method in table
    }
    for method, hashes in definitions.items():
        if len(hashes) > 1:
            print(
                f"warning: the runs of {method} were played by {len(hashes)} definitions {hashes}"
            )
    print(f"\nwall time {time.time() - start:.0f}s")
    if args.json:
        seihai.write_json(
            args.json,
            {
                "record": seihai.run_record(args.threads),
                "keys": [asdict(k) for k in keys],
                "table": table,
                "methods": definitions,
                "args": vars(args),
                # every run's episodes, so that a later table can take them (--runs-from)
                "episodes": [
                    {
                        "key": r["key"],
                        "seed": r["seed"],
                        "method": r["method"],
                        "scores": r["scores"].tolist(),
                        "milestones": r["milestones"].tolist(),
                        "agent_steps": r["agent_steps"],
                        "choice": r["choice"],
                        "commit": r["commit"],
                        "definition_hash": r["definition_hash"],
                    }
                    for r in runs
                    if r["method"] in table
                ],
            },
        )
    return table


if __name__ == "__main__":
    cli.run(main, parse_args())
