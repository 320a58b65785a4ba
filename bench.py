"""Pipeline benchmark: each stage's wall time and throughput beside the limit of the
same computation, measured in the same run on the same machine.

``python bench.py`` runs the default pipeline from nothing (``run_hierarchy.main`` with
``--compare`` into a fresh temp dir: dataset, codebooks, the five agents, the scheduler, the flat
baselines, then the evaluations of SEIHAI and of each baseline) and then measures, for each stage,
what it cannot beat on this machine:

* a pixel agent's training (choptree.py and flat SQIL, digstone.py, flat_bc.py and its GRU):
  gradient steps per second of its network alone (the script's network class and loss, Adam, random
  tensors of the batch shape its flags give), times the env frames (SQIL: ``--train-frequency``) or
  demo samples (LarMI, BC: the batch) per step;
* an evaluation (evaluate of SEIHAI and of each baseline; random_search.py's own): one
  forward pass of the acting network per env step played (time per row at the evaluation's batch
  size; in SEIHAI the scheduler on every step and each phase's agent on its own steps), plus the
  world's own cost at that batch size (a batched reset, then batched steps of random action vectors,
  times the batched steps the evaluation took);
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
    python bench.py --methods "SEIHAI (extended)"   # only that hierarchy's pipeline
    python bench.py --json bench.json   # also write the rows, the machine and the raw limits
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import choptree
import craft_iron
import craft_wooden
import digstone
import flat_bc
import mineworld
import mineworld.data
import random_search
import run_hierarchy
import scheduler
import search_ore
import seihai
from hierarchy.components import BASELINES, CODEBOOKS, HIERARCHIES, METHODS
from hierarchy.jobs import seed_pipeline
from hierarchy.pipeline import Pipeline
from mineworld import cli
from mineworld.data import DATASET_FILE, METADATA_FILE
from mineworld.demonstrator import play_episode
from mineworld.demos import episode_seeds
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW

# task -> its dataset
DEMONSTRATIONS = {"Treechop": seihai.TREECHOP, "ObtainDiamond": seihai.OBTAIN_DIAMOND}
COMPONENTS = {
    c.name: c
    for c in (
        CODEBOOKS,
        *(c for spec in HIERARCHIES.values() for c in (*spec.agents, spec.scheduler)),
        *BASELINES.values(),
    )
}
# Stages given their wall time only, and why they have no limit.
NO_LIMIT = {
    "discretize": "no limit: K-means and a Dirichlet-process mixture, no network",
    "craft_wooden": "no limit: a 64-64 MLP trained for seconds; the wall is reading the demos and "
    "its check",
    "craft_stone": "no limit: nothing trained (uniform over its action set); the wall is its "
    "online check",
    "craft_wooden_ensemble": "no limit: five 64-64 MLPs trained for seconds; the wall is reading "
    "the demos and its check",
    "craft_stone_bc_ensemble": "no limit: five 64-64 MLPs trained for seconds; the wall is reading "
    "the demos and its check",
    "scheduler": "no limit: a 64-64 MLP trained for seconds; the wall is reading the demos and its "
    "check",
    "scheduler_seven": "no limit: a 64-64 MLP trained for seconds; the wall is reading the demos "
    "and its check",
    "scheduler_seven_ensemble": "no limit: five 64-64 MLPs trained for seconds; the wall is "
    "reading the demos and its check",
    "scheduler_paper": "no limit: a 64-64 MLP trained for seconds; the wall is reading the demos "
    "and its check",
    "craft_iron": "no limit: a Dirichlet-process mixture and a 64-64 MLP trained for seconds; the "
    "wall is reading the demos and its check",
    "random_search_one": "no limit: nothing trained, and no evaluation (its actions are "
    "random_search's random_actions variant)",
}
TIMED_BLOCKS = 5


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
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
        help='benchmark the pipeline of only these methods, e.g. "SEIHAI (extended)" (default: '
        "run_hierarchy's --compare, every method)",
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
    cli.add_debug_flag(parser)
    return parser.parse_args(argv)


# -------------------------------------------------------------------------------------- the machine
def cores() -> int:
    """The cores this process may run on (nproc)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# -------------------------------------------------------------------------------------- limits
def seconds_per_call(call: Callable[[], Any], calls: int) -> float:
    """Seconds per call of ``call``: the fastest of TIMED_BLOCKS timed blocks of
    ``calls / TIMED_BLOCKS`` calls, after one untimed warm-up call (the limit is what the machine
    can do, so the least disturbed block counts)."""
    call()
    per_block, best = max(1, calls // TIMED_BLOCKS), math.inf
    for _ in range(TIMED_BLOCKS):
        start = time.perf_counter()
        for _ in range(per_block):
            call()
        best = min(best, (time.perf_counter() - start) / per_block)
    return best


def random_frames(batch: int, frame_stack: int) -> torch.Tensor:
    """(batch, frame_stack, 64, 64) uint8 frames, what the pixel networks take (a stack of grey
    frames, or search_ore.py --colour's three RGB planes)."""
    return torch.randint(0, 256, (batch, frame_stack, 64, 64), dtype=torch.uint8)


def random_vectors(batch: int) -> torch.Tensor:
    """(batch, 64) float32 observation vectors in the VectorObf box, what the MLPs take."""
    return torch.empty(batch, 64).uniform_(-1.2, 1.2)


def larmi_step_seconds(
    module: str, flags: dict[str, Any], codebook: np.ndarray, calls: int
) -> float:
    """Seconds per gradient step of a LarMI script's update alone (digstone.py's or search_ore.py's
    own network, margins and loss, Adam) at its flags' batch shape."""
    torch.set_num_threads(flags["threads"])
    batch = flags["batch_size"]
    if module == "digstone":
        k = flags["frame_stack"]
        model = digstone.QNetwork(k, len(codebook), flags["channels"], flags["hidden"])
        margins = digstone.margin_matrix(codebook, flags["margin"], flags["margin_by_distance"])
        loss_of = digstone.larmi_loss
    else:
        k = search_ore.input_channels(flags)
        model = search_ore.QNetwork(len(codebook), flags["channels"], flags["hidden"], k)
        margins, loss_of = (
            search_ore.margin_matrix(codebook, flags["margin"]),
            search_ore.larmi_loss,
        )
    optimizer = torch.optim.Adam(model.parameters(), lr=flags["learning_rate"])
    frames, actions = random_frames(batch, k), torch.randint(len(codebook), (batch,))

    def step() -> None:
        loss = loss_of(model(frames), actions, margins)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return seconds_per_call(step, calls)


def bc_sequences(flags: dict[str, Any]) -> tuple[int, int]:
    """(sequences, steps per sequence) of one flat_bc.py minibatch: single steps, or --seq-len
    windows (GRU)."""
    if flags["memory"] == "gru":
        return flags["streams"], flags["seq_len"]
    return flags["batch_size"], 1


def bc_step_seconds(flags: dict[str, Any], n_actions: int, calls: int) -> float:
    """Seconds per gradient step of flat_bc.py's update alone (its PolicyNetwork on frames and
    vectors, the masked cross-entropy, Adam) at its flags' batch shape."""
    torch.set_num_threads(flags["threads"])
    (sequences, seq_len), k = bc_sequences(flags), flags["frame_stack"]
    model = flat_bc.PolicyNetwork(
        k,
        n_actions,
        flags["channels"],
        flags["hidden"],
        flags["vector_hidden"] if flags["obs_vector"] else 0,
        flags["memory"],
        flags["prev_action_dim"] if flags["prev_action"] else 0,
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=flags["learning_rate"])
    frames = random_frames(sequences * seq_len, k).view(sequences, seq_len, k, 64, 64)
    vectors, mask = (
        random_vectors(sequences * seq_len).view(sequences, seq_len, 64),
        torch.ones(sequences, seq_len),
    )
    labels = torch.randint(n_actions, (sequences, seq_len))
    prev_actions = torch.randint(n_actions + 1, (sequences, seq_len))

    def step() -> None:
        loss = flat_bc.bc_loss(model(frames, vectors, prev_actions)[0], labels, mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return seconds_per_call(step, calls)


def forward_seconds_per_row(
    model: torch.nn.Module, inputs: tuple[torch.Tensor, ...], threads: int, calls: int
) -> float:
    """Seconds per row of one forward pass of ``model`` on the batch ``inputs``, under
    inference_mode."""
    torch.set_num_threads(threads)
    model.eval()
    with torch.inference_mode():
        return seconds_per_call(lambda: model(*inputs), calls) / len(inputs[0])


def world_seconds(
    env_id: str, env_kwargs: dict[str, Any], batch: int, steps: int, seed: int = 0
) -> dict[str, float]:
    """The world's own cost at ``batch`` envs: seconds of one batched reset and per batched step of
    uniformly random action vectors (pov rendering, obfuscation both ways and autoresets
    included)."""
    envs = mineworld.make_data_vec_env(env_id, batch, env_kwargs)
    actions = (
        np.random.default_rng(seed)
        .uniform(ACTION_LOW, ACTION_HIGH, (16, batch, 64))
        .astype(np.float32)
    )
    start = time.perf_counter()
    envs.reset(seed=seed)
    reset = time.perf_counter() - start
    turn = itertools.count()
    step = seconds_per_call(
        lambda: envs.step({"vector": actions[next(turn) % len(actions)]}), steps
    )
    envs.close()
    return {"reset_seconds": reset, "step_seconds": step}


def evaluation_limit_seconds(
    network_steps: list[tuple[int, float]], batched_steps: int, resets: int, world: dict[str, float]
) -> float:
    """Seconds an evaluation cannot beat: each (env steps, seconds per row) network's forward
    passes, plus the world's ``resets`` batched resets and ``batched_steps`` batched steps."""
    return (
        sum(steps * per_row for steps, per_row in network_steps)
        + resets * world["reset_seconds"]
        + batched_steps * world["step_seconds"]
    )


def dataset_steps(data_dir: str | Path) -> tuple[int, int]:
    """(demonstrations, steps) of the Treechop and ObtainDiamond datasets under ``data_dir``, from
    each trajectory's metadata (the Dense dataset holds the ObtainDiamond episodes again)."""
    demonstrations, steps = 0, 0
    for dataset in DEMONSTRATIONS.values():
        pipe = mineworld.data.make(dataset, data_dir=data_dir)
        for name in pipe.get_trajectory_names():
            demonstrations += 1
            steps += json.loads((Path(pipe.data_dir) / name / METADATA_FILE).read_text())[
                "duration_steps"
            ]
    return demonstrations, steps


def demonstrator_steps_per_second(data_dir: str | Path, episodes_per_task: int) -> float:
    """Steps/s of the scripted demonstrator playing in the world in one process (its policy, the
    world's step and the pov), over the first episodes of each task of the dataset (its seed and
    keys, from dataset.json)."""
    steps, start = 0, time.perf_counter()
    for task, dataset in DEMONSTRATIONS.items():
        info = json.loads(
            (
                Path(mineworld.data.make(dataset, data_dir=data_dir).data_dir) / DATASET_FILE
            ).read_text()
        )
        for index in range(episodes_per_task):
            world_seed, skill_seed = episode_seeds(info["made_with"]["seed"], task, index)
            steps += len(
                play_episode(
                    task, world_seed, skill_seed, info["obf_key"], info["texture_key"]
                ).action_vector
            )
    return steps / (time.perf_counter() - start)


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
def acting_network(
    name: str, artifacts: Path
) -> tuple[torch.nn.Module, Callable[[int], tuple[torch.Tensor, ...]]]:
    """The network the policy of component ``name`` runs on the rows it acts on, loaded from its
    artifact with the script's own loader, and a maker of its input batches."""
    path, module = str(artifacts / COMPONENTS[name].artifact), COMPONENTS[name].module
    if module in ("craft_wooden", "scheduler", "craft_iron"):
        mlp = {"craft_wooden": craft_wooden, "scheduler": scheduler, "craft_iron": craft_iron}[
            module
        ]
        return mlp.load_policy(path).model, lambda batch: (random_vectors(batch),)
    if module == "search_ore":
        model = search_ore.load_policy(path).model
        return model, lambda batch: (random_frames(batch, model.encoder[0].in_channels),)
    if module == "flat_bc":  # (B, 1, ...): sequences of one step
        policy = flat_bc.load_policy(path)
        return policy.model, lambda batch: (
            random_frames(batch, policy.stack.k)[:, None],
            random_vectors(batch)[:, None],
            torch.randint(len(policy.actions) + 1, (batch, 1)),
        )
    if module == "choptree":
        policy = choptree.load_policy(path)
        # --obs-vector: the network also takes the vector
        vector = policy.model.vector_branch is not None
        return (
            policy.model,
            lambda batch: (
                (random_frames(batch, policy.stack.k), random_vectors(batch))
                if vector
                else (random_frames(batch, policy.stack.k),)
            ),
        )
    policy = (
        random_search.load_policy(path).dig_stone
        if module == "random_search"
        else digstone.load_policy(path)
    )
    return policy.model, lambda batch: (random_frames(batch, policy.stack.k),)


class Limits:
    """The microbenchmarks of one pipeline run (``pipeline``: run_hierarchy's, which knows where its
    artifacts and metrics are), each measured once and kept (raw) for the JSON: a component's
    network per row at a batch size, the world at a batch size."""

    def __init__(self, pipeline: Pipeline, env_id: str, args: argparse.Namespace):
        self.artifacts, self.run_prefix, self.env_id, self.args = (
            pipeline.artifacts,
            pipeline.run_prefix,
            env_id,
            args,
        )
        self.env_kwargs = seihai.load_codebooks(pipeline.path(CODEBOOKS)).meta["env_kwargs"]
        self.raw: dict[str, Any] = {}

    def per_row(self, name: str, batch: int) -> float:
        key = f"forward seconds per row: {name} at batch {batch}"
        if key not in self.raw:
            model, inputs = acting_network(name, self.artifacts)
            self.raw[key] = forward_seconds_per_row(
                model, inputs(batch), self.args.threads, self.args.limit_calls
            )
        return self.raw[key]

    def world(self, batch: int) -> dict[str, float]:
        key = f"world seconds: {self.env_id} at batch {batch}"
        if key not in self.raw:
            self.raw[key] = world_seconds(
                self.env_id, self.env_kwargs, batch, self.args.world_steps
            )
        return self.raw[key]

    def evaluation(self, networks: list[tuple[str, int]], batch: int, batched_steps: int) -> float:
        """Limit seconds of one evaluation: ``networks`` (component, env steps it acted) at
        ``batch`` rows."""
        return evaluation_limit_seconds(
            [(steps, self.per_row(name, batch)) for name, steps in networks if steps],
            batched_steps,
            1,
            self.world(batch),
        )

    def artifact(self, name: str) -> tuple[dict[str, Any], dict[str, Any]]:
        return seihai.load_artifact(self.artifacts / COMPONENTS[name].artifact)

    def metrics(self, name: str) -> dict[str, Any]:
        """What the component's script wrote to runs/<run_name>/<script>.json (run_hierarchy's run
        names)."""
        component = COMPONENTS[name]
        path = Path("runs") / self.run_prefix / component.name / f"{component.module}.json"
        return json.loads(path.read_text())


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
        n_actions = len(payload["codebook"])
        frames_per_second = choptree.gradient_step_limit(
            argparse.Namespace(**flags), n_actions, calls
        )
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
    if method in HIERARCHIES:
        spec = HIERARCHIES[method]
        networks = [(spec.scheduler.name, result["env_steps"])] + [
            (component.name, result["agent_steps"][phase])
            for phase, component in zip(seihai.PHASES, spec.agents)
            if component.name != "craft_stone"
        ]  # it has no network
        note = "the scheduler on every step, each agent on its own: " + ", ".join(
            f"{phase} {steps:,}" for phase, steps in result["agent_steps"].items()
        )
    elif method == "random":
        networks, note = [], "no network (uniform actions): the limit is the world alone"
    else:
        component = BASELINES[method]
        networks, note = (
            [(component.name, result["env_steps"])],
            f"{component.module}.py's network on every step",
        )
    return stage_row(
        stage,
        wall,
        result["env_steps"],
        "env steps",
        result["wall_seconds"],
        limits.evaluation(networks, result["episodes"], result["batched_steps"]),
        f"{result['episodes']} episodes, {result['batched_steps']:,} batched steps; {note}",
    )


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


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Run the pipeline (from nothing by default), measure every stage's limit, print and return the
    table."""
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
