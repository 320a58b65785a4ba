"""Pipeline benchmark: each stage's wall time and throughput beside the limit of the
same computation, measured in the same run on the same machine.

``python bench.py`` runs the default pipeline from nothing (``run_hierarchy.main`` with
``--compare`` into a fresh temp dir: the dataset, the codebooks and every method's agents,
schedulers and baselines, then the evaluation of every method) and then measures, for each stage,
what it cannot beat on this machine:

* a pixel agent's training (choptree.py and flat SQIL, digstone.py, flat_bc.py and its GRU):
  gradient steps per second of its network alone (the script's network class and loss, Adam, random
  tensors of the batch shape its flags give), times the env frames (SQIL: ``--train-frequency``) or
  demo samples (LarMI, BC: the batch) per step;
* an evaluation (evaluate of SEIHAI and of each baseline; random_search.py's own): one
  forward pass of the acting network per env step played (time per row at the evaluation's batch
  size; in SEIHAI the scheduler on every step and each phase's agent on its own steps), plus the
  world's own cost at that batch size (a batched reset, then batched steps of random action vectors,
  times the batched steps the evaluation took); for a hierarchy, also that limit with each agent's
  passes at the mean rows they had (the split of each step among the agents);
* the dataset: the scripted demonstrator playing in the world (a sample of the dataset's own
  episodes, without compression or writing), one process per core.

discretize.py, the crafting agents and the scheduler run for seconds on tiny networks or none: their
rows give the wall time only. The ratio (throughput / limit, which is limit time / measured time) is
the figure; absolute times vary several-fold from machine to machine, so they are printed with the
CPU model and the load average at start and end. A limit is the fastest of five timed blocks (the
least disturbed on a shared machine), run after the pipeline on the torch threads the stage itself
used, on the CPU: on a loaded machine a stage and its limit can meet different loads, which moves
the ratio (even past 100%); compare ratios from idle runs.

    python bench.py                     # the default pipeline from nothing, then the table
    python bench.py --quick             # run_hierarchy's --quick sizes: every row, at tiny sizes
    python bench.py --methods "SEIHAI (extended, chosen iron)"   # only that hierarchy's pipeline
    python bench.py --json bench.json   # also write the rows, the machine and the raw limits
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

import run_hierarchy
import seihai
from hierarchy.components import BASELINES, HIERARCHIES, METHODS
from hierarchy.jobs import seed_pipeline
from hierarchy.limits import (
    COMPONENTS,
    DEMONSTRATIONS,
    Limits,
    bc_sequences,
    bc_step_seconds,
    dataset_steps,
    demonstrator_steps_per_second,
    dqfd_step_seconds,
    larmi_step_seconds,
    precision_limits,
    sqil_step_seconds,
)
from mineworld import cli

# Stages given their wall time only, and why they have no limit.
NO_LIMIT = {
    "discretize": "no limit: K-means and a Dirichlet-process mixture, no network",
    "craft_wooden": "no limit: a 64-64 MLP on the observation vector; the wall is reading the "
    "demos and training it",
    "craft_stone": "no limit: nothing trained (uniform over its action set); the wall is reading "
    "the demos",
    "craft_wooden_ensemble": "no limit: five 64-64 MLPs on the observation vector; the wall is "
    "reading the demos and training them",
    "craft_stone_bc_ensemble": "no limit: five 64-64 MLPs on the observation vector; the wall is "
    "reading the demos and training them",
    "scheduler": "no limit: a 64-64 MLP on the observation vector; the wall is reading the demos "
    "and training it",
    "scheduler_seven": "no limit: a 64-64 MLP on the observation vector; the wall is reading the "
    "demos and training it",
    "scheduler_seven_ensemble": "no limit: five 64-64 MLPs on the observation vector; the wall is "
    "reading the demos and training them",
    "scheduler_paper": "no limit: a 64-64 MLP on the observation vector; the wall is reading the "
    "demos and training it",
    "craft_iron": "no limit: a Dirichlet-process mixture and a 64-64 MLP; the wall is reading the "
    "demos and training them",
    "random_search_one": "no limit: nothing trained, and no evaluation (its actions are "
    "random_search's random_actions variant)",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="run_hierarchy's --quick sizes (tiny dataset, training and evaluations)",
    )
    parser.add_argument(
        "--data-dir",
        type=cli.output_dir,
        default=None,
        help="dataset root, written if missing (default: data/ inside --artifacts, so the dataset "
        "stage is measured too); an existing dataset is used as it is and not timed",
    )
    parser.add_argument(
        "--artifacts",
        type=cli.output_dir,
        default=None,
        help="directory of codebooks and checkpoints (default: a fresh temp dir, removed at the "
        "end, so every stage runs from nothing); the scripts' metrics go to runs/<its name>/",
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=None,
        help="benchmark the pipeline of only these methods, e.g. 'SEIHAI (extended, chosen iron)' "
        "(default: run_hierarchy's --compare, every method)",
    )
    parser.add_argument(
        "--episodes",
        type=cli.positive_int,
        default=None,
        help="evaluation episodes, one per env (default: run_hierarchy's, 200 or 8 with --quick)",
    )
    parser.add_argument(
        "--threads",
        type=cli.positive_int,
        default=2,
        help="torch CPU threads of the evaluations and of their limits (a training stage and its "
        "limit use its script's --threads)",
    )
    parser.add_argument(
        "--limit-calls",
        type=cli.positive_int,
        default=50,
        help="timed calls of each network microbenchmark, split into five blocks (the fastest "
        "counts)",
    )
    parser.add_argument(
        "--world-steps",
        type=cli.positive_int,
        default=100,
        help="timed batched world steps at each evaluation's batch size, split into five blocks",
    )
    parser.add_argument(
        "--demo-episodes",
        type=cli.positive_int,
        default=2,
        help="episodes of each task the demonstrator plays for the dataset's limit",
    )
    parser.add_argument(
        "--json",
        type=cli.output_file,
        default=None,
        help="also write the rows, the machine and the limits here",
    )
    parser.add_argument(
        "--precisions",
        action="store_true",
        help="run no pipeline: time ChopTree's and DigStone's steps and acting passes at each "
        "--precision, alternately at --threads, and print the table",
    )
    cli.add_debug_flag(parser)
    return parser.parse_args(argv)


# -------------------------------------------------------------------------------------- the machine
def cores() -> int:
    """The cores this process may run on (nproc)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# -------------------------------------------------------------------------------------- the table
def stage_row(
    stage: str,
    wall_seconds: float,
    work: float | None = None,
    unit: str = "",
    measured_seconds: float | None = None,
    limit_seconds: float | None = None,
    note: str = "",
) -> dict[str, Any]:
    """One row: ``work`` (frames, samples, env steps) done in ``measured_seconds`` (the part of the
    stage's wall it was done in) against ``limit_seconds``, the least time the same work takes;
    throughput = work / measured, limit = work / limit_seconds, ratio = throughput / limit."""
    row = {
        "stage": stage,
        "wall_seconds": wall_seconds,
        "work": work,
        "unit": unit,
        "measured_seconds": measured_seconds,
        "limit_seconds": limit_seconds,
        "throughput": None,
        "limit": None,
        "ratio": None,
        "note": note,
    }
    if work and measured_seconds:
        row["throughput"] = work / measured_seconds
        if limit_seconds:
            row["limit"], row["ratio"] = work / limit_seconds, limit_seconds / measured_seconds
    return row


def total_row(rows: list[dict[str, Any]], wall_seconds: float) -> dict[str, Any]:
    """The pipeline: its wall, and the ratio over the stages that have a limit (their limit times
    over the times they were measured in)."""
    limited = [r for r in rows if r["ratio"] is not None]
    measured = sum(r["measured_seconds"] for r in limited)
    limit = sum(r["limit_seconds"] for r in limited)
    return {
        "stage": "total",
        "wall_seconds": wall_seconds,
        "measured_seconds": measured,
        "limit_seconds": limit,
        "ratio": limit / measured if measured else None,
        "note": f"ratio over the {len(limited)} stages with a limit: {limit:.0f} s of limit in the "
        f"{measured:.0f} s they were measured in ({measured / wall_seconds:.0%} of the wall)"
        if wall_seconds
        else "",
    }


def _number(x: float | None, unit: str = "") -> str:
    return "n/a" if x is None else f"{x:,.0f}{unit}"


def _percent(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.0%}"


def format_table(rows: list[dict[str, Any]], total: dict[str, Any]) -> str:
    """The rows and the total as a markdown table."""
    lines = [
        "| stage | wall | work | throughput | limit | ratio | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        work = "" if r["work"] is None else f"{r['work']:,.0f} {r['unit']}"
        if work and r["measured_seconds"] is not None:
            work += f" in {r['measured_seconds']:.1f} s"
        lines.append(
            f"| {r['stage']} | {r['wall_seconds']:.1f} s | {work} | "
            f"{_number(r['throughput'], '/s')} | {_number(r['limit'], '/s')} | "
            f"{_percent(r['ratio'])} | {r['note']} |"
        )
    lines.append(
        f"| **total** | **{total['wall_seconds']:.1f} s** | | | | **{_percent(total['ratio'])}** | "
        f"{total['note']} |"
    )
    return "\n".join(lines)


# -------------------------------------------------------------------------------------- the stages
def dataset_row(wall: float, data_dir: Path, limits: Limits) -> dict[str, Any]:
    demonstrations, steps = dataset_steps(data_dir)
    rate = demonstrator_steps_per_second(data_dir, limits.args.demo_episodes)
    processes = min(cores(), demonstrations)  # mineworld.demos runs one worker process per core
    limits.raw["demonstrator steps per second (one process)"] = rate
    return stage_row(
        "dataset",
        wall,
        steps,
        "demo steps",
        wall,
        steps / (rate * processes),
        f"limit: the demonstrator in the world, {rate:,.0f} steps/s in one process "
        f"({len(DEMONSTRATIONS)} x {limits.args.demo_episodes} of its episodes), x {processes} "
        f"processes; no compression or writing",
    )


def training_row(name: str, wall: float, limits: Limits) -> dict[str, Any]:
    """A pixel agent's training against its gradient-step limit (its script's own flags and action
    count)."""
    payload, meta = limits.artifact(name)
    flags, metrics, calls = meta["flags"], limits.metrics(name), limits.args.limit_calls
    evaluation = (
        "; the wall adds its own evaluation "
        f"({metrics['wall_seconds'] - metrics['train_seconds']:.0f} s)"
        if "eval" in metrics
        else ""
    )
    module = COMPONENTS[name].module
    if module == "choptree":
        step = sqil_step_seconds(flags, len(payload["codebook"]), calls)
        frames_per_second = flags["train_frequency"] / step
        limits.raw[f"gradient steps, frames per second: {name}"] = frames_per_second
        frames = metrics["env_frames"]
        return stage_row(
            name,
            wall,
            frames,
            "env frames",
            metrics["train_seconds"],
            frames / frames_per_second,
            f"SQIL, batch {flags['batch_size']}, a gradient step per "
            f"{flags['train_frequency']} frames" + evaluation,
        )
    if module == "finetune_search":
        step = dqfd_step_seconds(flags, meta["init_flags"], payload["codebook"], calls)
        updates = metrics["updates"]
        limits.raw[f"gradient step seconds: {name}"] = step
        return stage_row(
            name,
            wall,
            updates * 2 * flags["batch_size"],
            "samples",
            metrics["train_seconds"],
            updates * step,
            f"DQfD, {flags['batch_size']} own and {flags['batch_size']} demo steps a batch, "
            f"{updates:,} updates; its time includes reading the rollouts and the demos"
            + evaluation,
        )
    if module in ("digstone", "search_ore"):
        step = larmi_step_seconds(module, flags, payload["codebook"], calls)
        # Both split each epoch's permutation into n_train // batch_size batches of about
        # batch_size.
        epochs, samples = flags["epochs"], flags["epochs"] * metrics["n_train"]
        updates = epochs * max(1, metrics["n_train"] // flags["batch_size"])
        what = (
            f"LarMI, batch {flags['batch_size']}, {epochs} epoch{'s' * (epochs != 1)} of "
            f"{metrics['n_train']:,} demo frames; its time includes reading the demos and scoring "
            "the validation split every epoch"
        )
    else:
        step = bc_step_seconds(flags, len(payload["actions"]), calls)
        (sequences, seq_len), updates = bc_sequences(flags), metrics["updates"]
        samples = updates * sequences * seq_len
        epochs = len(metrics["history"])
        batch = f"{sequences} x {seq_len} steps" if seq_len > 1 else f"{sequences}"
        what = (
            f"BC{' (GRU)' * (flags['memory'] == 'gru')}, batch {batch}, {updates:,} updates in "
            f"{epochs} epoch{'s' * (epochs != 1)}; its time includes reading the demos and "
            "validating every epoch"
        )
    limits.raw[f"gradient step seconds: {name}"] = step
    return stage_row(
        name, wall, samples, "samples", metrics["train_seconds"], updates * step, what + evaluation
    )


def random_search_row(wall: float, limits: Limits) -> dict[str, Any]:
    """random_search.py's stage: nothing is trained; its evaluations against DigStone's network and
    the world."""
    metrics = limits.metrics("random_search")
    if "eval" not in metrics:
        return stage_row(
            "random_search",
            wall,
            note="no limit: nothing trained, and no evaluation (--eval-episodes 0)",
        )
    results = metrics["eval"]
    batch = next(iter(results.values()))["episodes"]
    limit = sum(
        limits.evaluation([("random_search", r["env_steps"])], batch, r["batched_steps"])
        for r in results.values()
    )
    return stage_row(
        "random_search",
        wall,
        sum(r["env_steps"] for r in results.values()),
        "env steps",
        sum(r["wall_seconds"] for r in results.values()),
        limit,
        f"its {len(results)} evaluations ({', '.join(results)}) of {batch} episodes, DigStone's "
        "network on every step of the running episodes; the wall adds reading the demos",
    )


def evaluation_row(
    stage: str, wall: float, method: str, result: dict[str, Any], limits: Limits
) -> dict[str, Any]:
    """An evaluation of run_hierarchy against one forward pass per env step of its acting networks
    plus the world."""
    own_batches = None
    if method in HIERARCHIES:
        spec = HIERARCHIES[method]
        agents = [
            (phase, component.name)
            for phase, component in zip(seihai.PHASES, spec.agents)
            if component.name != "craft_stone"
        ]  # it has no network
        networks = [(spec.scheduler.name, result["env_steps"])] + [
            (name, result["agent_steps"][phase]) for phase, name in agents
        ]
        note = "the scheduler on every step, each agent on its own: " + ", ".join(
            f"{phase} {steps:,}" for phase, steps in result["agent_steps"].items()
        )
        own_batches = own_batch_limit(result, spec.scheduler.name, agents, limits)
        note += (
            f"; at the rows each agent's passes had (their mean), the limit is "
            f"{own_batches:.1f} s, a ratio of {own_batches / result['wall_seconds']:.0%}: the rest "
            "is outside the passes and the world's step"
        )
    elif method == "random":
        networks, note = [], "no network (uniform actions): the limit is the world alone"
    else:
        component = BASELINES[method]
        networks, note = (
            [(component.name, result["env_steps"])],
            f"{component.module}.py's network on every step",
        )
    row = stage_row(
        stage,
        wall,
        result["env_steps"],
        "env steps",
        result["wall_seconds"],
        limits.evaluation(networks, result["episodes"], result["batched_steps"]),
        f"{result['episodes']} episodes, {result['batched_steps']:,} batched steps; {note}",
    )
    return {**row, "own_batch_limit_seconds": own_batches}


def own_batch_limit(
    result: dict[str, Any], scheduler: str, agents: list[tuple[str, str]], limits: Limits
) -> float:
    """An evaluation's limit with each agent's forward passes at the rows they had: the calls an
    agent acted in, each at its mean rows per call (a hierarchy splits every batched step among
    its agents, and a network costs more per row on fewer rows), plus the scheduler and the world
    as in the whole-batch limit."""
    seconds = limits.evaluation(
        [(scheduler, result["env_steps"])], result["episodes"], result["batched_steps"]
    )
    for phase, name in agents:
        steps, calls = result["agent_steps"][phase], result["agent_calls"][phase]
        if calls:
            rows = max(1, round(steps / calls))
            seconds += steps * limits.per_row(name, rows)
    return seconds


def stage_rows(result: dict[str, Any], data_dir: Path, limits: Limits) -> list[dict[str, Any]]:
    """A row for every stage run_hierarchy.main ran (in its order), with the limits measured now."""
    seed = str(result["seeds"][0])
    evaluations = {
        f"evaluate {method} (seed {seed})": method for method in result["per_seed"][seed]
    }
    rows = []
    for stage in result["stages"]:
        name, wall = stage["stage"], stage["wall_seconds"]
        print(f"== limit of {name} ...", flush=True)
        if name == "dataset":
            rows.append(dataset_row(wall, data_dir, limits))
        elif name in NO_LIMIT:
            rows.append(stage_row(name, wall, note=NO_LIMIT[name]))
        elif name == "random_search":
            rows.append(random_search_row(wall, limits))
        elif name.startswith(("choose ", "record ")):
            rows.append(
                stage_row(
                    name,
                    wall,
                    note="no limit of its own: a hierarchy's play on training worlds, which a "
                    "choice scores or a later stage learns from (its cost per step is the "
                    "evaluation's)",
                )
            )
        elif name in evaluations:
            method = evaluations[name]
            rows.append(
                evaluation_row(name, wall, method, result["per_seed"][seed][method], limits)
            )
        else:
            rows.append(training_row(name, wall, limits))
    return rows


def pipeline_flags(args: argparse.Namespace, data_dir: Path, artifacts: Path) -> list[str]:
    """The run_hierarchy.py flags of the benchmarked pipeline: ``--methods`` or every method."""
    flags = [
        *(["--methods", *args.methods] if args.methods else ["--compare"]),
        "--data-dir",
        str(data_dir),
        "--artifacts",
        str(artifacts),
        "--threads",
        str(args.threads),
    ]
    flags += ["--quick"] if args.quick else []
    return flags + (["--episodes", str(args.episodes)] if args.episodes else [])


def precisions(args: argparse.Namespace) -> dict[str, Any]:
    """``--precisions``: the limits at each precision, the best of three rounds, the order of the
    precisions reversed in the second."""
    orders = [("float32", "bfloat16"), ("bfloat16", "float32"), ("float32", "bfloat16")]
    rounds = [precision_limits(args.threads, args.limit_calls, order) for order in orders]
    best = {p: {k: min(r[p][k] for r in rounds) for k in rounds[0][p]} for p in rounds[0]}
    print(f"CPU: {seihai.cpu_model()}, nproc {cores()}, --threads {args.threads}")
    print("| limit | float32 | bfloat16 | ratio |\n|---|---|---|---|")
    for key, full in best["float32"].items():
        low = best["bfloat16"][key]
        print(f"| {key} | {full:.2f} | {low:.2f} | {full / low:.2f}x |")
    report = {"cpu_model": seihai.cpu_model(), "threads": args.threads, "best": best}
    if args.json:
        seihai.write_json(args.json, {**report, "rounds": rounds})
    return report


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Run the pipeline (from nothing by default), measure every stage's limit, print and return the
    table (``--precisions``: only the precision limits)."""
    if args.precisions:
        return precisions(args)
    machine = {
        "cpu_model": seihai.cpu_model(),
        "nproc": cores(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "load_average_start": load_average(),
    }
    print(
        f"CPU: {machine['cpu_model']}, nproc {machine['nproc']}; load average at start "
        f"{machine['load_average_start']}",
        flush=True,
    )
    own_artifacts = args.artifacts is None
    artifacts = Path(args.artifacts or tempfile.mkdtemp(prefix="bench_"))
    data_dir = Path(args.data_dir) if args.data_dir else artifacts / "data"
    try:
        flags = pipeline_flags(args, data_dir, artifacts)
        pipeline_args = run_hierarchy.parse_args(flags)
        result = run_hierarchy.main(pipeline_args)
        limits_start = time.time()
        limits = Limits(
            seed_pipeline(pipeline_args, pipeline_args.seeds[0]),
            pipeline_args.env_id,
            args,
        )
        rows = stage_rows(result, data_dir, limits)
        limits_seconds = time.time() - limits_start
    finally:
        if own_artifacts:
            shutil.rmtree(artifacts, ignore_errors=True)
    total = total_row(rows, result["wall_seconds"])
    machine["load_average_end"] = load_average()
    command = ["python", "bench.py", *sys.argv[1:]]
    print(
        f"\n{' '.join(command)}: CPU {machine['cpu_model']}, nproc {machine['nproc']}, torch "
        f"{machine['torch']}; load average at start {machine['load_average_start']}, at end "
        f"{machine['load_average_end']} (1, 5, 15 min); limits measured in {limits_seconds:.0f} s "
        "after the run"
    )
    print(format_table(rows, total))
    seed = str(result["seeds"][0])
    report = {
        "command": command,
        "machine": machine,
        "rows": rows,
        "total": total,
        "limits": limits.raw,
        "limits_seconds": limits_seconds,
        "pipeline_flags": flags,
        "mean_scores": {method: r["mean_score"] for method, r in result["per_seed"][seed].items()},
    }
    if args.json:
        seihai.write_json(args.json, report)
    return report


if __name__ == "__main__":
    cli.run(main, parse_args())
