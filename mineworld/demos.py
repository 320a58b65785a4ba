"""Write the demonstration dataset in MineRL's layout: ``python -m mineworld.demos --out DIR``.

Each demonstration is one ``demonstrator.play_episode``; ObtainDiamond demonstrations are written twice, to
``MineRLObtainDiamondVectorObf-v0`` (sparse reward) and ``MineRLObtainDiamondDenseVectorObf-v0`` (dense), as
MineRL's dataset holds the same trajectories under both. Episodes run in parallel worker processes. Each
trajectory is built in a hidden temp dir beside its final place and renamed into it, so an interrupted run
leaves only whole trajectories; a rerun removes stale temps and writes only what is missing.

The pov dominates both time and size, and the sparse and dense copies differ only in ``reward``, so each array
is deflated once and the same bytes go into both npz files (``_write_npz``, a minimal zip writer: the standard
``zipfile`` cannot take already-compressed data); the files are ordinary npz files for ``np.load``.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from mineworld.data import (ACTION_KEY, DATASET_FILE, METADATA_FILE, NPZ_FILE, POV_KEY, REWARD_KEY,
                            TEMP_WRITE_PREFIX, VECTOR_KEY, DatasetError, atomic_write)
from mineworld.demonstrator import Episode, play_episode

# Demonstrated task -> the env datasets its episodes go to (Episode.rewards keys).
DATASETS = {"Treechop": ("Treechop",), "ObtainDiamond": ("ObtainDiamond", "ObtainDiamondDense")}
TEMP = TEMP_WRITE_PREFIX  # prefix of unfinished writes; hidden from mineworld.data (it skips dot-names)
# zlib level, np.savez_compressed's. On the default dataset's pov: 284 B/frame at 69 us/frame; level 1 is 754 B/frame
# at 28 us/frame. Both fit the budgets; 6 keeps the dataset under 0.4 GB.
LEVEL = 6
STEP_MS = 50  # MineRL's metadata duration_ms: 20 ticks a second


def env_dir_name(reward_env: str) -> str:
    """MineRL's directory name of a dataset, e.g. ``MineRLObtainDiamondDenseVectorObf-v0``."""
    return f"MineRL{reward_env}VectorObf-v0"


def episode_seeds(seed: int, task: str, index: int) -> tuple[int, int]:
    """The world and skill seeds of demonstration ``index`` of ``task``: independent streams per dataset seed,
    task and index, so adding demonstrations never changes existing ones."""
    world_seed, skill_seed = np.random.SeedSequence([seed, list(DATASETS).index(task), index]).generate_state(2)
    return int(world_seed), int(skill_seed)


def trajectory_name(index: int, world_seed: int) -> str:
    return f"{index:04d}-world{world_seed}"


@dataclass(frozen=True)
class _Job:
    out: str
    task: str
    index: int
    seed: int
    obf_key: int
    texture_key: int
    play: Callable[..., Episode]


def write_dataset(out: str | os.PathLike, treechop: int = 200, obtain_diamond: int = 200, seed: int = 0,
                  obf_key: int = 0, texture_key: int = 0, workers: int | None = None,
                  play: Callable[..., Episode] = play_episode, log: Callable[[str], None] = print) -> dict:
    """Write (or complete) the dataset under ``out`` and return its summary (see ``summarize``). ``play`` has
    ``demonstrator.play_episode``'s signature (tests pass stand-ins); ``workers`` defaults to the cores."""
    out = os.fspath(out)
    start = time.perf_counter()
    counts = {"Treechop": treechop, "ObtainDiamond": obtain_diamond}
    for task, reward_envs in DATASETS.items():
        for reward_env in reward_envs:
            _prepare_env_dir(out, reward_env, seed, obf_key, texture_key)
    todo = [_Job(out, task, i, seed, obf_key, texture_key, play)
            for task in ("ObtainDiamond", "Treechop")  # the long episodes first, for load balance
            for i in range(counts[task]) if _missing(out, task, i, seed)]
    log(f"writing {len(todo)} of {treechop} Treechop + {obtain_diamond} ObtainDiamond demonstrations to {out} "
        f"with {workers or os.cpu_count()} workers (obf_key={obf_key}, texture_key={texture_key}, seed={seed})")
    with Pool(workers) as pool:
        for done, row in enumerate(pool.imap_unordered(_run_job, todo), 1):
            log(f"[{done}/{len(todo)}] {row['task']} {row['name']}: {row['steps']} steps, success={row['success']}, "
                f"{row['seconds']:.1f}s ({time.perf_counter() - start:.0f}s elapsed)")
    summary = summarize(out, counts, seed)
    summary["wall_seconds"] = time.perf_counter() - start
    log(format_summary(summary))
    return summary


def _prepare_env_dir(out: str, reward_env: str, seed: int, obf_key: int, texture_key: int) -> None:
    """Create the env dir with its dataset.json, or check an existing one matches; remove stale temps."""
    env_dir = os.path.join(out, env_dir_name(reward_env))
    os.makedirs(env_dir, exist_ok=True)
    for name in os.listdir(env_dir):
        if name.startswith(TEMP):  # a write interrupted by an earlier run
            path = os.path.join(env_dir, name)
            shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    info = {"env_id": f"mineworld/{reward_env}VectorObf-v0", "obf_key": obf_key, "texture_key": texture_key,
            "made_with": {"writer": "mineworld.demos", "demonstrator": "mineworld.demonstrator.play_episode",
                          "seed": seed}}
    path = os.path.join(env_dir, DATASET_FILE)
    if os.path.exists(path):
        with open(path) as f:
            existing = json.load(f)
        if existing != info:
            raise DatasetError(f"{path}: this dataset was made with {existing}, not {info}; resume it with the "
                               f"same --seed/--obf-key/--texture-key or write to another --out")
        return
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(info, indent=1)))


def _missing(out: str, task: str, index: int, seed: int) -> list[str]:
    name = trajectory_name(index, episode_seeds(seed, task, index)[0])
    return [r for r in DATASETS[task] if not os.path.isfile(os.path.join(out, env_dir_name(r), name, NPZ_FILE))]


def _run_job(job: _Job) -> dict:
    """Play one demonstration and write its missing trajectories (in a worker process)."""
    begin = time.perf_counter()
    world_seed, skill_seed = episode_seeds(job.seed, job.task, job.index)
    name = trajectory_name(job.index, world_seed)
    episode = job.play(job.task, world_seed, skill_seed, job.obf_key, job.texture_key)
    _check_episode(episode, job.task, name)
    shared = [_deflate(POV_KEY, episode.pov), _deflate(VECTOR_KEY, episode.obs_vector),
              _deflate(ACTION_KEY, episode.action_vector)]
    for reward_env in _missing(job.out, job.task, job.index, job.seed):
        reward = episode.rewards[reward_env].astype(np.float32)
        metadata = {"success": bool(episode.success), "duration_steps": len(reward),
                    "duration_ms": STEP_MS * len(reward), "total_reward": float(reward.sum(dtype=np.float64)),
                    "stream_name": name, "env_id": f"mineworld/{reward_env}VectorObf-v0", "world_seed": world_seed,
                    "skill_seed": skill_seed, "obf_key": job.obf_key, "texture_key": job.texture_key,
                    "demonstrator": episode.meta}
        _write_trajectory(os.path.join(job.out, env_dir_name(reward_env)), name,
                          shared + [_deflate(REWARD_KEY, reward)], metadata)
    return {"task": job.task, "name": name, "steps": len(episode.action_vector), "success": bool(episode.success),
            "seconds": time.perf_counter() - begin}


def _check_episode(episode: Episode, task: str, name: str) -> None:
    n = len(episode.action_vector)
    shapes = {"pov": (episode.pov.shape, (n + 1, 64, 64, 3)), "obs_vector": (episode.obs_vector.shape, (n + 1, 64)),
              **{f"rewards[{r!r}]": (episode.rewards[r].shape, (n,)) for r in DATASETS[task]}}
    bad = {k: v for k, v in shapes.items() if v[0] != v[1]}
    if bad or episode.pov.dtype != np.uint8:
        raise ValueError(f"demonstration {task} {name}: bad Episode arrays (shape, expected): {bad}, "
                         f"pov dtype {episode.pov.dtype}")


def _write_trajectory(env_dir: str, name: str, members: list[_Member], metadata: dict) -> None:
    """Write ``env_dir/name/{rendered.npz, metadata.json}`` atomically: into a temp dir, then one rename."""
    temp = os.path.join(env_dir, f"{TEMP}{name}-{os.getpid()}")
    os.makedirs(temp)
    _write_npz(os.path.join(temp, NPZ_FILE), members)
    with open(os.path.join(temp, METADATA_FILE), "w") as f:
        json.dump(metadata, f, indent=1, default=_json_default)
    os.rename(temp, os.path.join(env_dir, name))


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


# ---------------------------------------------------------------------- npz writing from compressed bytes
@dataclass(frozen=True)
class _Member:
    """One npz entry, deflated: ``name`` is the array's key + ``.npy``."""

    name: str
    crc: int
    size: int
    data: bytes


def _deflate(key: str, array: np.ndarray) -> _Member:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.ascontiguousarray(array))
    raw = buffer.getbuffer()
    compressor = zlib.compressobj(LEVEL, zlib.DEFLATED, -15)  # raw deflate, as zip stores it
    data = compressor.compress(raw) + compressor.flush()
    return _Member(f"{key}.npy", zlib.crc32(raw), len(raw), data)


def _write_npz(path: str, members: list[_Member]) -> None:
    """A zip of deflated members (no zip64: every member and the file stay under 4 GiB)."""
    dos_date, attributes, central = 0x21, 0o644 << 16, []  # 1980-01-01: no timestamps, so files are reproducible
    with open(path, "wb") as f:
        for m in members:
            offset, name = f.tell(), m.name.encode()
            if max(m.size, offset + len(m.data)) >= 2**32:
                raise ValueError(f"{path}: {m.name} is too large for a zip without zip64")
            f.write(struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, dos_date, m.crc, len(m.data), m.size,
                                len(name), 0) + name)
            f.write(m.data)
            central.append(struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 0x0314, 20, 0, 8, 0, dos_date, m.crc,
                                       len(m.data), m.size, len(name), 0, 0, 0, 0, attributes, offset) + name)
        start = f.tell()
        f.write(b"".join(central))
        f.write(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), f.tell() - start, start, 0))


# ---------------------------------------------------------------------- summary
def summarize(out: str | os.PathLike, counts: dict[str, int], seed: int) -> dict:
    """Per demonstrated task (from the metadata of demonstrations 0..count-1): number, success rate, median
    length, and the fraction of demonstrations that obtained each item; plus the dataset's disk usage."""
    out = os.fspath(out)
    tasks = {}
    for task, count in counts.items():
        metas = []
        for i in range(count):
            path = os.path.join(out, env_dir_name(task), trajectory_name(i, episode_seeds(seed, task, i)[0]),
                                METADATA_FILE)
            with open(path) as f:
                metas.append(json.load(f))
        items = list(dict.fromkeys(item for m in metas for item in m["demonstrator"].get("items", {})))  # tree order
        tasks[task] = {"demonstrations": count,
                       "success_rate": float(np.mean([m["success"] for m in metas])) if metas else 0.0,
                       "median_steps": float(np.median([m["duration_steps"] for m in metas])) if metas else 0.0,
                       "item_rates": {item: float(np.mean([m["demonstrator"]["items"].get(item, -1) >= 0
                                                           for m in metas])) for item in items}}
    return {"tasks": tasks, "disk_bytes": _disk_usage(out)}


def format_summary(summary: dict) -> str:
    lines = []
    for task, s in summary["tasks"].items():
        lines.append(f"{task}: {s['demonstrations']} demonstrations, success {s['success_rate']:.1%}, "
                     f"median length {s['median_steps']:.0f} steps")
        lines += [f"  {item:<16} {rate:6.1%}" for item, rate in s["item_rates"].items() if rate > 0]
        never = [item for item, rate in s["item_rates"].items() if rate == 0]
        if never:
            lines.append(f"  never obtained: {', '.join(never)}")
    wall = f"wall time {summary['wall_seconds']:.1f}s, " if "wall_seconds" in summary else ""
    lines.append(f"{wall}disk {summary['disk_bytes'] / 1e9:.3f} GB")
    return "\n".join(lines)


def _disk_usage(path: str) -> int:
    """Bytes allocated on disk under ``path`` (what ``du`` counts)."""
    return sum(os.stat(os.path.join(root, f)).st_blocks * 512 for root, _, files in os.walk(path) for f in files)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m mineworld.demos", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="data root (MINERL_DATA_ROOT) to write or complete")
    parser.add_argument("--treechop", type=int, default=200, help="Treechop demonstrations")
    parser.add_argument("--obtain-diamond", type=int, default=200, help="ObtainDiamond demonstrations")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed: world and skill seeds derive from it")
    parser.add_argument("--obf-key", type=int, default=0, help="VectorObf key of observations and actions")
    parser.add_argument("--texture-key", type=int, default=0, help="texture atlas key of the pov")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    args = parser.parse_args(argv)
    write_dataset(args.out, args.treechop, args.obtain_diamond, args.seed, args.obf_key, args.texture_key,
                  args.workers)


if __name__ == "__main__":
    main()
