"""Write the demonstration dataset in MineRL's layout: ``python -m mineworld.demos --out DIR``.

Each demonstration is one ``demonstrator.play_episode``, written as one trajectory (same name) into
every dataset of its task that was asked for (``--datasets``), as MineRL's data holds the same
trajectories under several env names: by default ``MineRLTreechopVectorObf-v0``,
``MineRLObtainDiamondVectorObf-v0`` (sparse reward) and ``MineRLObtainDiamondDenseVectorObf-v0``
(dense); also the raw, non-obfuscated ``MineRLTreechop-v0``, ``MineRLObtainDiamond(Dense)-v0`` (the
raw actions the demonstrator took, enums as item names) and
``MineRLObtainIronPickaxe(Dense)(VectorObf)-v0`` (the ObtainDiamond demonstration up to its iron
pickaxe). The layout is MineRL's data version 3 (a ``VERSION`` file, ``v3_`` trajectory names,
metadata.json's field types), and ``--video`` adds MineRL's ``recording.mp4`` (OpenCV, the optional
extra), so minerl's own reader can load the data. Episodes run in parallel worker processes. Each
trajectory is built in a hidden temp dir beside its final place and renamed into it, so an
interrupted run leaves only whole trajectories; a rerun removes stale temps and writes only what is
missing or damaged: each metadata.json records its rendered.npz's byte count and sha256, which the
rerun (and every reader) checks. One writer at a time: the data root is locked while writing, and a
second writer stops with an error naming the first one's process.

The pov dominates both time and size, and the datasets of one demonstration differ only in
``reward`` (and the raw ones in their action and state keys), so each array is deflated once and the
same bytes go into every npz file that holds it (``_write_npz``, a minimal zip writer: the standard
``zipfile`` cannot take already-compressed data); the files are ordinary npz files for ``np.load``.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import functools
import io
import json
import os
import shutil
import struct
import time
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from mineworld import cli
from mineworld import items as T
from mineworld.data import (
    ACTION_KEY,
    DATA_VERSION,
    DATASET_FILE,
    FILE_PREFIX,
    METADATA_FILE,
    MINERL_NAMES,
    NPZ_BYTES_KEY,
    NPZ_FILE,
    NPZ_SHA256_KEY,
    POV_KEY,
    REWARD_KEY,
    TEMP_WRITE_PREFIX,
    VECTOR_KEY,
    VERSION_FILE,
    VIDEO_FILE,
    DatasetError,
    atomic_write,
    check_version,
    file_sha256,
    import_opencv,
)
from mineworld.demonstrator import Episode, play_episode
from mineworld.registration import ENV_IDS
from mineworld.rules import TASKS

# Demonstrated task -> the reward streams its episodes carry (Episode.rewards keys).
DATASETS = {"Treechop": ("Treechop",), "ObtainDiamond": ("ObtainDiamond", "ObtainDiamondDense")}
DEFAULT_DATASETS = (
    "MineRLTreechopVectorObf-v0",
    "MineRLObtainDiamondVectorObf-v0",
    "MineRLObtainDiamondDenseVectorObf-v0",
)
# the datasets seihai.load_demos reads: an ObtainDiamond episode under both reward streams
OBTAIN_DIAMOND_VECTOR_OBF = DEFAULT_DATASETS[1:]
ALL_DATASETS = tuple(MINERL_NAMES.values())
# prefix of unfinished writes; hidden from mineworld.data (it skips dot-names)
TEMP = TEMP_WRITE_PREFIX
FPS = 20  # MineRL's recording.mp4 frame rate
# zlib level, np.savez_compressed's: smaller files than level 1's at a higher write cost
# (docs/world.md).
LEVEL = 6
STEP_MS = 50  # MineRL's metadata duration_ms: 20 ticks a second
LOCK_FILE = ".mineworld-demos.lock"  # in the data root; a dot-name, like the temps


def dataset_env(dataset: str) -> tuple[str, bool]:
    """A dataset name -> (its env's task in ``rules.TASKS``, obfuscated), e.g.
    ``("ObtainDiamond", True)``."""
    ids = {name: env_id for env_id, name in MINERL_NAMES.items()}
    if dataset not in ids:
        raise ValueError(f"unknown dataset {dataset!r}; use one of {ALL_DATASETS}")
    return ENV_IDS[ids[dataset]]


def demonstrated_task(env: str) -> str:
    """The demonstrations an env's dataset is made from: Treechop's, else ObtainDiamond's
    (IronPickaxe's are ObtainDiamond's up to the iron pickaxe)."""
    return "Treechop" if env == "Treechop" else "ObtainDiamond"


def episode_seeds(seed: int, task: str, index: int) -> tuple[int, int]:
    """The world and skill seeds of demonstration ``index`` of ``task``: independent streams per
    dataset seed, task and index, so adding demonstrations never changes existing ones."""
    world_seed, skill_seed = np.random.SeedSequence(
        [seed, list(DATASETS).index(task), index]
    ).generate_state(2)
    return int(world_seed), int(skill_seed)


def trajectory_name(index: int, world_seed: int) -> str:
    return f"{FILE_PREFIX}{index:04d}-world{world_seed}"


@dataclass(frozen=True)
class _Job:
    out: str
    task: str
    index: int
    seed: int
    obf_key: int
    texture_key: int
    datasets: tuple[str, ...]
    video: bool
    play: Callable[..., Episode]


def write_dataset(
    out: str | os.PathLike,
    treechop: int = 200,
    obtain_diamond: int = 200,
    seed: int = 0,
    obf_key: int = 0,
    texture_key: int = 0,
    workers: int | None = None,
    datasets: Sequence[str] = DEFAULT_DATASETS,
    video: bool = False,
    play: Callable[..., Episode] = play_episode,
    log: Callable[[str], None] = print,
) -> dict:
    """Write (or complete) the ``datasets`` under ``out`` and return their summary (see
    ``summarize``); ``video`` adds recording.mp4 (needs OpenCV). ``play`` has
    ``demonstrator.play_episode``'s signature (tests pass stand-ins); ``workers`` defaults to the
    cores."""
    out = os.fspath(out)
    start = time.perf_counter()
    datasets = tuple(dict.fromkeys(datasets))
    for dataset in datasets:
        dataset_env(dataset)  # refuses unknown names before anything is written
    if video:
        import_opencv("--video (recording.mp4)")
    counts = {"Treechop": treechop, "ObtainDiamond": obtain_diamond}
    if min(counts.values()) < 0 or (workers is not None and workers < 1):
        raise ValueError(f"demonstration counts {counts} must be >= 0 and workers ({workers}) >= 1")
    with dataset_lock(out):
        _prepare_root(out)
        made_with = {
            "writer": "mineworld.demos",
            "demonstrator": "mineworld.demonstrator.play_episode",
            "seed": seed,
            "video": video,
        }
        for dataset in datasets:
            _prepare_env_dir(out, dataset, obf_key, texture_key, made_with)
        todo = [
            _Job(out, task, i, seed, obf_key, texture_key, datasets, video, play)
            for task in ("ObtainDiamond", "Treechop")  # the long episodes first, for load balance
            for i in range(counts[task])
            if _missing(out, task, i, seed, datasets)
        ]
        for job in todo:
            for path in _damaged(out, job.task, job.index, seed, datasets):
                log(
                    f"{path}: damaged or incomplete (its rendered.npz does not match "
                    "metadata.json), rewriting it"
                )
        log(
            f"writing {len(todo)} of {treechop} Treechop + {obtain_diamond} ObtainDiamond "
            f"demonstrations to {out} with {workers or os.cpu_count()} workers (obf_key={obf_key}, "
            f"texture_key={texture_key}, seed={seed})"
        )
        with Pool(workers) as pool, cli.progress(len(todo), "demonstrations", "demo") as bar:
            for done, row in enumerate(pool.imap_unordered(_run_job, todo), 1):
                bar.update()
                log(
                    f"[{done}/{len(todo)}] {row['task']} {row['name']}: {row['steps']} steps, "
                    f"success={row['success']}, {row['seconds']:.1f}s "
                    f"({time.perf_counter() - start:.0f}s elapsed)"
                )
        summary = summarize(out, counts, seed, datasets)
    summary["wall_seconds"] = time.perf_counter() - start
    log(format_summary(summary))
    return summary


@contextlib.contextmanager
def dataset_lock(out: str) -> Iterator[None]:
    """Hold an exclusive lock on the data root ``out`` while writing into it; a second writer stops
    at once with a DatasetError naming the holder's pid. The lock is an flock on
    ``out/.mineworld-demos.lock``, which the kernel releases when its holder exits, however it
    exits: a lock file left by a killed writer is stale and taken over (its pid is read only for the
    message). The holder removes the file when it is done."""
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, LOCK_FILE)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise DatasetError(
                f"{out}: another writer (pid {holder}) is writing this dataset; wait for it to "
                f"finish, or write to another --out"
            ) from None
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)  # the previous holder removed this file as we locked it: lock the new one
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        # while still holding the lock, so no one can lock the removed file unnoticed
        os.unlink(path)
        os.close(fd)


def _prepare_root(out: str) -> None:
    """Write MineRL's VERSION marker into a new data root, or check an existing one's; a root
    holding data of mineworld's earlier layout (no marker, no ``v3_`` names) is not mixed with the
    new one."""
    os.makedirs(out, exist_ok=True)
    if os.path.exists(os.path.join(out, VERSION_FILE)):
        check_version(out)
        return
    for entry in sorted(os.listdir(out)):
        env_dir = os.path.join(out, entry)
        if (
            entry.startswith("MineRL")
            and os.path.isdir(env_dir)
            and any(
                not name.startswith(TEMP) and name != DATASET_FILE for name in os.listdir(env_dir)
            )
        ):
            raise DatasetError(
                f"{env_dir}: data of mineworld's earlier layout (no {VERSION_FILE} file in {out}, "
                f"no {FILE_PREFIX} names); it still reads as it is, but write new data to another "
                "--out"
            )
    atomic_write(
        os.path.join(out, VERSION_FILE), lambda tmp: Path(tmp).write_text(str(DATA_VERSION))
    )


def _prepare_env_dir(
    out: str, dataset: str, obf_key: int, texture_key: int, made_with: dict[str, Any]
) -> None:
    """Create the env dir with its dataset.json (its env, keys and ``made_with``: what wrote it),
    or check an existing one matches; remove stale temps."""
    env_dir = os.path.join(out, dataset)
    os.makedirs(env_dir, exist_ok=True)
    for name in os.listdir(env_dir):
        if name.startswith(TEMP):  # a write interrupted by an earlier run
            path = os.path.join(env_dir, name)
            shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    env, obfuscated = dataset_env(dataset)
    info = {
        "env_id": f"mineworld/{env}{'VectorObf' if obfuscated else ''}-v0",
        "obf_key": obf_key,
        "texture_key": texture_key,
        "made_with": made_with,
    }
    path = os.path.join(env_dir, DATASET_FILE)
    if os.path.exists(path):
        try:
            with open(path) as f:
                existing = json.load(f)
        except (OSError, ValueError) as err:
            raise DatasetError(
                f"{path}: cannot read ({err}); delete it (or the whole {out}) to write afresh"
            ) from err
        if existing != info:
            raise DatasetError(
                f"{path}: this dataset was made with {existing}, not {info}; resume it with the "
                f"same --seed/--obf-key/--texture-key or write to another --out"
            )
        return
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(info, indent=1)))


def _missing(out: str, task: str, index: int, seed: int, datasets: Sequence[str]) -> list[str]:
    """The ``datasets`` of ``task``'s demonstrations whose copy of demonstration ``index`` is absent
    or damaged."""
    name = trajectory_name(index, episode_seeds(seed, task, index)[0])
    return [
        d
        for d in datasets
        if demonstrated_task(dataset_env(d)[0]) == task
        and not _complete(os.path.join(out, d, name))
    ]


def _damaged(out: str, task: str, index: int, seed: int, datasets: Sequence[str]) -> list[str]:
    """The trajectory directories of demonstration ``index`` that exist but are not complete."""
    name = trajectory_name(index, episode_seeds(seed, task, index)[0])
    paths = [
        os.path.join(out, d, name) for d in datasets if demonstrated_task(dataset_env(d)[0]) == task
    ]
    return [p for p in paths if os.path.exists(p) and not _complete(p)]


def _complete(directory: str) -> bool:
    """Whether a trajectory was written whole: its metadata.json reads and its rendered.npz has the
    recorded sha256 (one written before checksums were recorded: its zip members pass their
    CRCs)."""
    try:
        with open(os.path.join(directory, METADATA_FILE)) as f:
            recorded = json.load(f).get(NPZ_SHA256_KEY)
        npz = os.path.join(directory, NPZ_FILE)
        if recorded is not None:
            return file_sha256(npz) == recorded
        with zipfile.ZipFile(npz) as archive:
            return archive.testzip() is None
    except (OSError, ValueError, AttributeError, EOFError, zipfile.BadZipFile, zlib.error):
        return False


def _run_job(job: _Job) -> dict:
    """Play one demonstration and write its missing trajectories (in a worker process)."""
    begin = time.perf_counter()
    world_seed, skill_seed = episode_seeds(job.seed, job.task, job.index)
    name = trajectory_name(job.index, world_seed)
    episode = job.play(job.task, world_seed, skill_seed, job.obf_key, job.texture_key)
    _check_episode(episode, job.task, name)
    _write_episode(
        job.out,
        name,
        episode,
        _missing(job.out, job.task, job.index, job.seed, datasets=job.datasets),
        {
            "world_seed": world_seed,
            "skill_seed": skill_seed,
            "obf_key": job.obf_key,
            "texture_key": job.texture_key,
            "demonstrator": episode.meta,
        },
        job.video,
    )
    return {
        "task": job.task,
        "name": name,
        "steps": len(episode.action_vector),
        "success": bool(episode.success),
        "seconds": time.perf_counter() - begin,
    }


def _write_episode(
    out: str,
    name: str,
    episode: Episode,
    datasets: Sequence[str],
    provenance: dict[str, Any],
    video: bool = False,
) -> None:
    """Write ``episode`` as trajectory ``name`` of each of ``datasets`` under ``out``, with
    ``provenance`` added to each metadata.json. The arrays the datasets share are deflated once."""
    # (npz key, steps kept) -> deflated once, shared by datasets
    members: dict[tuple[str, int], _Member] = {}
    videos: dict[int, str] = {}  # steps kept -> a recording.mp4 already written

    def member(key: str, steps: int, array: Callable[[], np.ndarray]) -> _Member:
        if (key, steps) not in members:
            members[key, steps] = _deflate(key, array())
        return members[key, steps]

    for dataset in datasets:
        env, obfuscated = dataset_env(dataset)
        steps, success = _kept_steps(episode, env)
        reward = episode.rewards[env.replace("IronPickaxe", "Diamond")][:steps].astype(np.float32)
        pov = member(POV_KEY, steps, lambda steps=steps: episode.pov[: steps + 1])
        if obfuscated:
            npz = [
                pov,
                member(VECTOR_KEY, steps, lambda steps=steps: episode.obs_vector[: steps + 1]),
                member(ACTION_KEY, steps, lambda steps=steps: episode.action_vector[:steps]),
            ]
        else:
            npz = [pov] + [
                member(key, steps, lambda v=value: v)
                for key, value in _raw_streams(episode, steps, f"episode {name}").items()
            ]
        metadata = {
            "success": str(success),
            "duration_ms": STEP_MS * steps,
            "duration_steps": steps,
            "total_reward": float(reward.sum(dtype=np.float64)),
            "stream_name": name,
            "true_video_frame_count": steps + 1,
            "env_id": f"mineworld/{env}{'VectorObf' if obfuscated else ''}-v0",
            **provenance,
        }
        write_video = None
        if video:
            write_video = functools.partial(_video, videos.get(steps), episode.pov[: steps + 1])
        written = _write_trajectory(
            os.path.join(out, dataset),
            name,
            npz + [_deflate(REWARD_KEY, reward)],
            metadata,
            write_video,
        )
        videos.setdefault(steps, os.path.join(written, VIDEO_FILE))


def write_episodes(
    out: str | os.PathLike,
    episodes: Iterable[tuple[str, Episode, dict[str, Any]]],
    obf_key: int,
    texture_key: int,
    made_with: dict[str, Any],
    datasets: Sequence[str] = OBTAIN_DIAMOND_VECTOR_OBF,
) -> int:
    """Write a new data root ``out`` of ``episodes`` (name, ObtainDiamond Episode, provenance for
    its metadata.json), each a trajectory of every one of ``datasets``, played elsewhere (not by
    the demonstrator: ``made_with`` says by what, in each dataset.json). The root is built in a
    hidden temp dir beside ``out`` and renamed into place at the end, replacing what was there: an
    interrupted write leaves the old root or none, never part of one. Returns the episodes
    written."""
    out = os.fspath(out).rstrip(os.sep)
    parent, base = os.path.dirname(out) or ".", os.path.basename(out)
    os.makedirs(parent, exist_ok=True)
    for stale in os.listdir(parent):  # an interrupted write's
        if stale.startswith(f"{TEMP}{base}-"):
            shutil.rmtree(os.path.join(parent, stale))
    temp = os.path.join(parent, f"{TEMP}{base}-{os.getpid()}")
    _prepare_root(temp)
    for dataset in datasets:
        _prepare_env_dir(temp, dataset, obf_key, texture_key, made_with)
    written = 0
    for name, episode, provenance in episodes:
        _check_episode(episode, "ObtainDiamond", name)
        _write_episode(temp, name, episode, datasets, provenance)
        written += 1
    if os.path.exists(out):
        shutil.rmtree(out)
    os.rename(temp, out)
    return written


def _kept_steps(episode: Episode, env: str) -> tuple[int, bool]:
    """How many steps of ``episode`` ``env``'s dataset keeps, and whether they reach its goal: an
    env whose goal comes before the demonstrated task's (ObtainIronPickaxe) ends on the step that
    obtained it."""
    steps = len(episode.action_vector)
    if not _kept_steps_differ(env):
        return steps, bool(episode.success)
    first = episode.meta.get("items", {}).get(TASKS[env].goal_item, -1)
    return (first + 1, True) if first >= 0 else (steps, False)


def _kept_steps_differ(env: str) -> bool:
    """Whether ``env``'s goal is another than its demonstrations' (so its dataset may cut them
    short)."""
    return TASKS[env].goal_item != TASKS[demonstrated_task(env)].goal_item


def _raw_streams(episode: Episode, steps: int, what: str) -> dict[str, np.ndarray]:
    """The raw MineRL npz streams of the first ``steps`` steps, v3's keys: ``action$<key>`` (0/1),
    ``action$camera``, the enums as item names, ``observation$inventory$<item>`` and
    ``observation$equipped_items.mainhand.{damage, maxDamage, type}`` (the type as a name)."""
    act, state = episode.raw_actions, episode.raw_state
    if act is None or state is None:
        raise ValueError(
            f"{what}: the Episode has no raw_actions/raw_state, which the raw datasets are made of"
        )
    streams = {f"action${k}": act.keys[:steps, i].astype(np.int64) for i, k in enumerate(T.KEYS)}
    streams["action$camera"] = act.camera[:steps].astype(np.float32)
    for k, names in T.ENUMS.items():
        streams[f"action${k}"] = np.array(names)[getattr(act, k)[:steps]]
    rows = steps + 1
    for i, item in enumerate(T.INVENTORY_ITEMS):
        streams[f"observation$inventory${item}"] = state["inventory"][:rows, i].astype(np.int64)
    hand = state["mainhand"][:rows]
    streams["observation$equipped_items.mainhand.damage"] = state["damage"][:rows].astype(np.int64)
    streams["observation$equipped_items.mainhand.maxDamage"] = T.MAX_DAMAGE[hand]
    streams["observation$equipped_items.mainhand.type"] = np.array(T.MAINHAND)[hand]
    return streams


def _video(source: str | None, frames: np.ndarray, path: str) -> None:
    """recording.mp4 of ``frames``: a copy of ``source`` (the same frames, already encoded) where
    there is one."""
    if source is not None:
        shutil.copyfile(source, path)
    else:
        write_video(path, frames)


def write_video(path: str, frames: np.ndarray) -> None:
    """MineRL's recording.mp4: the RGB ``frames`` at 20 fps as MPEG-4 ('mp4v'), which OpenCV
    (minerl's reader) decodes back, lossily; the npz pov stays the exact copy."""
    cv2 = import_opencv(f"{path}: writing {VIDEO_FILE}")
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), FPS, (width, height))
    if not writer.isOpened():
        raise DatasetError(f"{path}: OpenCV cannot write an mp4v video here")
    for frame in frames:
        writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
    writer.release()


def _check_episode(episode: Episode, task: str, name: str) -> None:
    n = len(episode.action_vector)
    shapes = {
        "pov": (episode.pov.shape, (n + 1, 64, 64, 3)),
        "obs_vector": (episode.obs_vector.shape, (n + 1, 64)),
        **{f"rewards[{r!r}]": (episode.rewards[r].shape, (n,)) for r in DATASETS[task]},
    }
    bad = {k: v for k, v in shapes.items() if v[0] != v[1]}
    if bad or episode.pov.dtype != np.uint8:
        raise ValueError(
            f"demonstration {task} {name}: bad Episode arrays (shape, expected): {bad}, pov dtype "
            f"{episode.pov.dtype}"
        )


def _write_trajectory(
    env_dir: str,
    name: str,
    members: list[_Member],
    metadata: dict,
    video: Callable[[str], None] | None = None,
) -> str:
    """Write ``env_dir/name/{rendered.npz, metadata.json[, recording.mp4]}`` atomically: into a temp
    dir, then one rename. Returns the trajectory's directory."""
    temp = os.path.join(env_dir, f"{TEMP}{name}-{os.getpid()}")
    final = os.path.join(env_dir, name)
    os.makedirs(temp)
    try:
        npz = os.path.join(temp, NPZ_FILE)
        _write_npz(npz, members)
        metadata = {
            **metadata,
            NPZ_BYTES_KEY: os.path.getsize(npz),
            NPZ_SHA256_KEY: file_sha256(npz),
        }
        with open(os.path.join(temp, METADATA_FILE), "w") as f:
            json.dump(metadata, f, indent=1, default=_json_default)
        if video is not None:
            video(os.path.join(temp, VIDEO_FILE))
    except OSError as err:
        if err.filename is None:  # e.g. ENOSPC from a write(): name the trajectory
            raise OSError(err.errno, err.strerror or str(err), final) from err
        raise
    # a damaged copy (the writer holds the lock: no one else is writing it)
    if os.path.isdir(final):
        shutil.rmtree(final)
    os.rename(temp, final)
    return final


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


# ---------------------------------------------------------------- npz writing from compressed bytes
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
    # 1980-01-01: no timestamps, so files are reproducible
    dos_date, attributes, central = 0x21, 0o644 << 16, []
    with open(path, "wb") as f:
        for m in members:
            offset, name = f.tell(), m.name.encode()
            if max(m.size, offset + len(m.data)) >= 2**32:
                raise ValueError(f"{path}: {m.name} is too large for a zip without zip64")
            f.write(
                struct.pack(
                    "<IHHHHHIIIHH",
                    0x04034B50,
                    20,
                    0,
                    8,
                    0,
                    dos_date,
                    m.crc,
                    len(m.data),
                    m.size,
                    len(name),
                    0,
                )
                + name
            )
            f.write(m.data)
            central.append(
                struct.pack(
                    "<IHHHHHHIIIHHHHHII",
                    0x02014B50,
                    0x0314,
                    20,
                    0,
                    8,
                    0,
                    dos_date,
                    m.crc,
                    len(m.data),
                    m.size,
                    len(name),
                    0,
                    0,
                    0,
                    0,
                    attributes,
                    offset,
                )
                + name
            )
        start = f.tell()
        f.write(b"".join(central))
        f.write(
            struct.pack(
                "<IHHHHIIH",
                0x06054B50,
                0,
                0,
                len(members),
                len(members),
                f.tell() - start,
                start,
                0,
            )
        )


# ---------------------------------------------------------------- summary
def summarize(
    out: str | os.PathLike,
    counts: dict[str, int],
    seed: int,
    datasets: Sequence[str] = DEFAULT_DATASETS,
) -> dict:
    """Per demonstrated task (from the metadata of demonstrations 0..count-1 in one of ``datasets``
    made of them, one holding them whole where there is one): number, success rate, median length,
    and the fraction of demonstrations that obtained each item; plus the dataset's disk usage."""
    out = os.fspath(out)
    tasks = {}
    for task, count in counts.items():
        made_of = sorted(
            (d for d in datasets if demonstrated_task(dataset_env(d)[0]) == task),
            key=lambda d: _kept_steps_differ(dataset_env(d)[0]),
        )
        if not made_of:
            continue
        metas = []
        for i in range(count):
            path = os.path.join(
                out, made_of[0], trajectory_name(i, episode_seeds(seed, task, i)[0]), METADATA_FILE
            )
            with open(path) as f:
                metas.append(json.load(f))
        # tree order
        items = list(
            dict.fromkeys(item for m in metas for item in m["demonstrator"].get("items", {}))
        )
        tasks[task] = {
            "demonstrations": count,
            "success_rate": float(np.mean([m["success"] == "True" for m in metas]))
            if metas
            else 0.0,
            "median_steps": float(np.median([m["duration_steps"] for m in metas]))
            if metas
            else 0.0,
            "item_rates": {
                item: float(np.mean([m["demonstrator"]["items"].get(item, -1) >= 0 for m in metas]))
                for item in items
            },
        }
    return {"tasks": tasks, "disk_bytes": _disk_usage(out)}


def format_summary(summary: dict) -> str:
    lines = []
    for task, s in summary["tasks"].items():
        lines.append(
            f"{task}: {s['demonstrations']} demonstrations, success {s['success_rate']:.1%}, "
            f"median length {s['median_steps']:.0f} steps"
        )
        lines += [f"  {item:<16} {rate:6.1%}" for item, rate in s["item_rates"].items() if rate > 0]
        never = [item for item, rate in s["item_rates"].items() if rate == 0]
        if never:
            lines.append(f"  never obtained: {', '.join(never)}")
    wall = f"wall time {summary['wall_seconds']:.1f}s, " if "wall_seconds" in summary else ""
    lines.append(f"{wall}disk {summary['disk_bytes'] / 1e9:.3f} GB")
    return "\n".join(lines)


def _disk_usage(path: str) -> int:
    """Bytes allocated on disk under ``path`` (what ``du`` counts)."""
    return sum(
        os.stat(os.path.join(root, f)).st_blocks * 512
        for root, _, files in os.walk(path)
        for f in files
    )


PROG = "python -m mineworld.demos"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=cli.HelpFormatter
    )
    parser.add_argument(
        "--out",
        type=cli.output_dir,
        required=True,
        help="data root (MINERL_DATA_ROOT) to write or complete",
    )
    parser.add_argument(
        "--treechop", type=cli.nonnegative_int, default=200, help="Treechop demonstrations"
    )
    parser.add_argument(
        "--obtain-diamond",
        type=cli.nonnegative_int,
        default=200,
        help="ObtainDiamond demonstrations",
    )
    parser.add_argument(
        "--seed",
        type=cli.seed,
        default=0,
        help="dataset seed: world and skill seeds derive from it",
    )
    parser.add_argument(
        "--obf-key", type=cli.seed, default=0, help="VectorObf key of observations and actions"
    )
    parser.add_argument(
        "--texture-key", type=cli.seed, default=0, help="texture atlas key of the pov"
    )
    parser.add_argument(
        "--workers",
        type=cli.positive_int,
        default=None,
        help="worker processes (default: all cores)",
    )
    parser.add_argument(
        "--datasets",
        nargs="+",
        default=list(DEFAULT_DATASETS),
        choices=ALL_DATASETS + ("all",),
        metavar="NAME",
        help="MineRL datasets to write, or 'all' (default: %(default)s; known: "
        f"{', '.join(ALL_DATASETS)})",
    )
    parser.add_argument(
        "--video",
        action="store_true",
        help="also write MineRL's recording.mp4 per trajectory, so that minerl's own reader loads "
        "the data (needs OpenCV: pip install -r requirements-minerl.txt)",
    )
    cli.add_debug_flag(parser)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    cli.run(
        lambda args: write_dataset(
            args.out,
            args.treechop,
            args.obtain_diamond,
            args.seed,
            args.obf_key,
            args.texture_key,
            args.workers,
            ALL_DATASETS if "all" in args.datasets else args.datasets,
            args.video,
        ),
        parse_args(argv),
        PROG,
    )


if __name__ == "__main__":
    main()
