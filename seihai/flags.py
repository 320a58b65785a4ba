"""The command-line flags every component script shares: the run's seed, output and name, the
phase-start evaluation, the device, threads and data parallelism."""

from __future__ import annotations

import argparse
import itertools
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

from mineworld import cli
from seihai.codebooks import DEFAULT_CODEBOOKS
from seihai.phases import eval_seed


def torch_device(text: str) -> str:
    """argparse type of ``--device``: a device torch knows and this machine has (``cpu``, ``cuda``,
    ``cuda:1``)."""
    try:
        device = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a torch device (cpu, cuda, cuda:N, mps)"
        ) from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise argparse.ArgumentTypeError(f"{text!r}: this torch has no CUDA device (use cpu)")
    return text


def has_native_bfloat16(device: str) -> bool:
    """Whether ``device`` computes in bfloat16 natively, so that autocast to it is cheaper than
    float32: a CUDA device that supports it, or a CPU whose flags (Linux's /proc/cpuinfo) include
    AVX-512 BF16 or AMX-BF16. Elsewhere oneDNN emulates bfloat16, often slower than float32."""
    device = torch.device(device)
    if device.type == "cuda":  # Ampere (compute capability 8) and later
        return torch.cuda.get_device_capability(device)[0] >= 8
    if device.type != "cpu":
        return False
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


# --precision's values; a file records one of the two resolved ones (PRECISIONS[1:])
PRECISIONS = ("auto", "float32", "bfloat16")


def add_precision_flag(parser: argparse.ArgumentParser) -> None:
    """``--precision``, the arithmetic of a pixel network's body; ``resolve_precision`` turns its
    ``auto`` into what runs."""
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="arithmetic of all but the network's dueling head, which stays float32: bfloat16 "
        "makes a CPU step about 1.1 to 1.4x cheaper where the CPU has native bfloat16 (AVX-512 "
        "BF16, AMX); auto: bfloat16 where the device has it, else float32 (the file records which "
        "ran and acts in it)",
    )


def is_bfloat16(precision: str) -> bool:
    """Whether a resolved ``--precision`` is bfloat16; anything but float32 or bfloat16 (an
    unresolved auto, a typo) is refused."""
    if precision not in PRECISIONS[1:]:
        raise ValueError(f"precision {precision!r}: expected float32 or bfloat16")
    return precision == "bfloat16"


def recorded_precision(flags: dict) -> str:
    """The precision an artifact's recorded flags say it ran in: a file that records none ran
    float32, as every file did before the flag."""
    return flags.get("precision", "float32")


def resolve_precision(args: argparse.Namespace) -> None:
    """Replace ``args.precision == "auto"`` by the precision ``args.device`` runs."""
    if args.precision == "auto":
        args.precision = "bfloat16" if has_native_bfloat16(args.device) else "float32"


def add_run_flags(
    parser: argparse.ArgumentParser,
    script: str,
    out: str | None,
    seeds: str,
    out_help: str = "where to write the agent",
    codebooks: bool = True,
    data: bool = True,
) -> None:
    """The flags every component script opens with: ``--data-dir`` (unless ``data`` is False),
    ``--codebooks`` (unless ``codebooks`` is False), ``--out`` (default ``out``), ``--seed``
    (``seeds`` says what it seeds) and ``--run-name`` (default ``<script>__<seed>__...``)."""
    if data:
        parser.add_argument(
            "--data-dir", type=str, default="data", help="dataset root (python -m mineworld.demos)"
        )
    if codebooks:
        parser.add_argument(
            "--codebooks",
            type=str,
            default=DEFAULT_CODEBOOKS,
            help="codebooks written by discretize.py (actions and the learned thresholds)",
        )
    parser.add_argument(
        "--out",
        type=cli.output_file,
        default=out,
        help=out_help,
    )
    parser.add_argument("--seed", type=cli.seed, default=1, help=f"seed of {seeds}")
    parser.add_argument(
        "--run-name",
        type=cli.run_name,
        default=None,
        help=f"metrics go to runs/<run_name>/ (default: {script}__<seed>__<time>__<pid>-<n>)",
    )


def add_eval_flags(
    parser: argparse.ArgumentParser,
    episodes: int,
    max_steps: int | None,
    what: str = "online evaluation episodes",
) -> None:
    """``--eval-episodes`` (``what``; 0 skips the evaluation), ``--eval-seed`` and, unless
    ``max_steps`` is None, ``--eval-max-steps``."""
    parser.add_argument(
        "--eval-episodes", type=cli.nonnegative_int, default=episodes, help=f"{what} (0: skip)"
    )
    parser.add_argument(
        "--eval-seed",
        type=eval_seed,
        default="tuning",
        help="evaluation worlds: tuning, reporting or an integer world seed (env i plays "
        "eval-seed + i)",
    )
    if max_steps is not None:
        parser.add_argument(
            "--eval-max-steps",
            type=cli.positive_int,
            default=max_steps,
            help="step budget of each evaluation episode",
        )


def add_compute_flags(
    parser: argparse.ArgumentParser, threads: bool = False, data_parallel: bool = False
) -> None:
    """``--device``; for scripts whose training is torch-bound, ``--threads``; for those whose
    gradient step can split its minibatch (data_parallel_pool), ``--data-parallel``."""
    if threads:
        parser.add_argument("--threads", type=cli.positive_int, default=2, help="torch CPU threads")
    if data_parallel:
        parser.add_argument(
            "--data-parallel",
            action=argparse.BooleanOptionalAction,
            default=False,
            help="on the CPU, split each minibatch into --threads shards whose passes run at once, "
            "one torch thread each, and add their gradients (the same update, rounded otherwise): "
            "the step 1.47x cheaper where OpenMP's threads sleep (OMP_WAIT_POLICY=PASSIVE), no "
            "cheaper where they spin; off: one pass on --threads torch threads",
        )
    parser.add_argument("--device", type=torch_device, default="cpu", help="torch device")


def data_parallel_pool(args: argparse.Namespace) -> ThreadPoolExecutor | None:
    """With ``args.data_parallel`` on the CPU and more than one thread: torch on one thread, and a
    pool of ``args.threads`` workers, one per minibatch shard, each running its shard's passes on
    its own thread (torch's kernels release the GIL); otherwise None, torch on ``args.threads``
    threads."""
    if args.data_parallel and args.threads > 1 and torch.device(args.device).type == "cpu":
        torch.set_num_threads(1)
        return ThreadPoolExecutor(args.threads, thread_name_prefix="minibatch-shard")
    torch.set_num_threads(args.threads)
    return None


_RUNS = itertools.count()


def default_run_name(script: str, seed: int) -> str:
    """``<script>__<seed>__<unix time>`` as CleanRL names runs, plus the process id and a
    per-process count, so two runs started in the same second (in one process or several) never
    share ``runs/<run_name>/``."""
    return f"{script}__{seed}__{int(time.time())}__{os.getpid()}-{next(_RUNS)}"
