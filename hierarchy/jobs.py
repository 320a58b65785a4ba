"""The jobs of run_hierarchy.py: per training seed, make every artifact its methods play
(``train_seed``), then evaluate each (seed, method) (``run_job``); here one after another, in
``--workers`` local processes, or as Ray tasks (``run_jobs``)."""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

import mineworld
import seihai
import video
from hierarchy.components import BASELINES, HIERARCHIES, SHIELD
from hierarchy.milestones import table3
from hierarchy.pipeline import (
    CHOICE,
    Pipeline,
    ensure_method,
    hierarchy_maker,
    method_spec,
    shielded,
    training_frames,
)
from hierarchy.play import evaluate
from hierarchy.policy import Hierarchy


def seed_pipeline(args: argparse.Namespace, seed: int) -> Pipeline:
    """The pipeline of one training seed: ``--artifacts`` itself for a single seed, else its seed<k>
    subdirectory."""
    artifacts = (
        Path(args.artifacts) if len(args.seeds) == 1 else Path(args.artifacts) / f"seed{seed}"
    )
    return Pipeline(
        Path(args.data_dir),
        artifacts,
        args.quick,
        args.device,
        mineworld.minerl_compat.is_minerl_id(args.env_id),
        seed,
        args.threads,
        args.component_evals,
        args.precision,
    )


def train_seed(
    args: argparse.Namespace, seed: int, methods: tuple[str, ...], cwd: str | None = None
) -> list[dict[str, Any]]:
    """Make every artifact ``methods`` need for one training seed, one after another, and return the
    stages. main runs one such job per seed before any evaluation, so no two processes ever train
    the same artifact (the hierarchies of a seed share agents, such as the paper's ChopTree)."""
    if cwd is not None:
        os.chdir(cwd)
    pipeline = seed_pipeline(args, seed)
    codebooks = pipeline.codebooks()
    torch.set_num_threads(args.threads)
    for method in methods:
        ensure_method(pipeline, args, method, codebooks)
    return pipeline.stages


def run_job(
    args: argparse.Namespace, seed: int, method: str, cwd: str | None = None
) -> dict[str, Any]:
    """One (seed, method) job: make the method's artifacts for this seed if missing (main has made
    them with train_seed), then evaluate it on the evaluation worlds. Returns evaluate()'s result
    plus the env frames its training used and the job's stages. ``cwd``: the directory the relative
    paths (data, artifacts, runs/) are relative to, for a job running in another process."""
    if cwd is not None:
        os.chdir(cwd)
    pipeline = seed_pipeline(args, seed)
    codebooks = pipeline.codebooks()
    torch.set_num_threads(args.threads)
    env_kwargs = codebooks.meta["env_kwargs"]
    extra: dict[str, Any] = {}
    metas = ensure_method(pipeline, args, method, codebooks)
    if method in HIERARCHIES:
        spec = method_spec(method, metas)
        if CHOICE in metas:
            extra["choice"] = {k: metas[CHOICE][k] for k in ("mean_scores", "chosen", "candidates")}
        make = hierarchy_maker(pipeline, args, spec, codebooks, metas[spec.scheduler.name])

        def hierarchy() -> Hierarchy:
            return make(pipeline.load(SHIELD) if shielded(args, method) else None)

        policy = hierarchy()
    elif method == "random":
        policy = seihai.RandomCodebookPolicy(codebooks.flat_actions, seed)
    else:
        policy = pipeline.load(BASELINES[method])
    frames = training_frames(metas)
    extra["env_frames"] = {**frames, "total": sum(frames.values())}
    seihai.seed_everything(seed)
    result = pipeline.stage(
        f"evaluate {method} (seed {seed})",
        lambda: evaluate(
            policy, args.env_id, env_kwargs, args.episodes, args.max_steps, args.eval_seed
        ),
    )
    if method in HIERARCHIES:
        if not spec.seven_rows:
            result.update(table3(result["milestones"], result["scores"], paper=True))
        result["agent_steps"] = dict(zip(seihai.PHASES, policy.phase_steps.tolist()))
        result["agent_calls"] = dict(zip(seihai.PHASES, policy.phase_calls.tolist()))
        if policy.shield is not None:
            result["shield_replaced"] = policy.shield.replaced
    # fresh agents: filming neither depends on nor changes the play
    if method in HIERARCHIES and args.capture_video:
        result["videos"] = pipeline.stage(
            f"film {method} (seed {seed})",
            lambda: video.record_hierarchy_episodes(
                hierarchy(),
                args.env_id,
                env_kwargs,
                video.EPISODES,
                args.max_steps,
                args.eval_seed,
                Path("videos") / pipeline.run_prefix / spec.films,
            ),
        )
    return {**result, **extra, "training_seed": seed, "stages": pipeline.stages}


def run_jobs(
    args: argparse.Namespace, function: Callable[..., Any], jobs: list[tuple[Any, ...]]
) -> list[Any]:
    """``function(args, *job)`` for each job (train_seed's or run_job's), here one after another, in
    ``--workers`` local processes, or as Ray tasks."""
    if args.ray_address:
        import ray  # optional: requirements-ray.txt

        if not ray.is_initialized():
            ray.init(address=args.ray_address)  # Ray's "local": a new instance, not a running one
        # Each task imports this project and resolves paths as the driver does: on a cluster, every
        # node needs the project at the same path and the data and artifacts on a shared filesystem.
        here = str(Path(__file__).resolve().parent.parent)
        remote_job = ray.remote(function).options(
            num_cpus=args.threads, runtime_env={"env_vars": {"PYTHONPATH": here}}
        )
        return ray.get([remote_job.remote(args, *job, os.getcwd()) for job in jobs])
    if args.workers > 1:
        # fresh interpreters: no forked torch thread pools
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=context) as pool:
            return list(pool.map(function, [args] * len(jobs), *zip(*jobs)))
    return [function(args, *job) for job in jobs]
