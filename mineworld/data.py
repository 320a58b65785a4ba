"""``mineworld.data``: MineRL's dataset API (``minerl.data``) over a MineRL-layout directory, plus fast paths.

Layout, MineRL's: ``DATA_ROOT/<MineRL env name>/<trajectory>/{rendered.npz, metadata.json[, recording.mp4]}``.
rendered.npz holds MineRL's flattened keys ``reward`` (N,), ``action$vector`` (N, 64), ``observation$vector``
(N+1, 64) and, in data written by ``python -m mineworld.demos``, ``observation$pov`` (N+1, 64, 64, 3) uint8;
real MineRL data keeps the pov in recording.mp4, read here with MineRL's frame alignment (``align_frames``)
when the optional video reader is installed (``pip install -r requirements-minerl.txt``). mineworld's writer
also leaves ``DATA_ROOT/<env>/dataset.json``, what the data was made with, so consumers can build the matching
env from the data alone (``pipeline.env_kwargs``) and refuse a mismatched one (``pipeline.check_env_kwargs``).

Every problem with the files raises ``DatasetError`` naming the file.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mineworld.minerl_compat import is_minerl_id
from mineworld.rules import TASKS

MINERL_NAMES = {f"mineworld/{task}VectorObf-v0": f"MineRL{task}VectorObf-v0" for task in TASKS}
NPZ_FILE, METADATA_FILE, VIDEO_FILE, DATASET_FILE = "rendered.npz", "metadata.json", "recording.mp4", "dataset.json"
REWARD_KEY, ACTION_KEY, VECTOR_KEY, POV_KEY = "reward", "action$vector", "observation$vector", "observation$pov"
TEMP_PREFIX = "."  # writers build trajectories in hidden dirs and rename them into place; readers skip these
TEMP_WRITE_PREFIX = ".tmp-"  # atomic_write's temp files, cleaned up by writers that find them stale
VIDEO_EXTRA = "pip install -r requirements-minerl.txt"

StepRange = tuple[int | None, int | None]


class DatasetError(ValueError):
    """A dataset file is missing, malformed or does not match what was asked for; the message names it."""


@dataclass
class Trajectory:
    """One whole demonstration, N steps: the obs arrays have N+1 rows (the last is the final observation).
    ``pov`` is None when loaded with ``include_pov=False``."""

    pov: np.ndarray | None  # (N+1, 64, 64, 3) uint8
    obs_vector: np.ndarray  # (N+1, 64) float32
    action_vector: np.ndarray  # (N, 64) float32
    reward: np.ndarray  # (N,) float32
    metadata: dict[str, Any]

    def __len__(self) -> int:
        return len(self.reward)


def minerl_name(environment: str) -> str:
    """``mineworld/ObtainDiamondVectorObf-v0`` or ``MineRLObtainDiamondVectorObf-v0`` -> the MineRL name."""
    if environment in MINERL_NAMES.values():
        return environment
    if environment in MINERL_NAMES:
        return MINERL_NAMES[environment]
    raise ValueError(f"unknown dataset environment {environment!r}; use one of {sorted(MINERL_NAMES.values())} "
                     f"or {sorted(MINERL_NAMES)}")


def make(environment: str, data_dir: str | os.PathLike | None = None,
         video_reader: Callable[[str], np.ndarray] | None = None) -> DataPipeline:
    """``minerl.data.make``: the dataset of ``environment`` under ``data_dir``, else ``$MINERL_DATA_ROOT``.
    ``video_reader(path) -> (T, 64, 64, 3) uint8 RGB frames`` decodes recording.mp4 (real MineRL data only);
    the default needs the optional extra."""
    root = data_dir if data_dir is not None else os.environ.get("MINERL_DATA_ROOT")
    if not root:
        raise DatasetError("no data_dir given and $MINERL_DATA_ROOT is not set; pass data_dir or export "
                           "MINERL_DATA_ROOT=DIR (write a dataset with: python -m mineworld.demos --out DIR)")
    env_dir = os.path.join(os.fspath(root), minerl_name(environment))
    if not os.path.isdir(env_dir):
        have = sorted(os.listdir(root)) if os.path.isdir(root) else "no such directory"
        raise DatasetError(f"{env_dir}: no dataset directory for {environment} (data root holds: {have})")
    return DataPipeline(env_dir, video_reader or read_video)


class DataPipeline:
    """The trajectories of one environment. Mirrors ``minerl.data.DataPipeline`` (``get_trajectory_names``,
    ``load_data``, ``batch_iter``) and adds whole-array access for training code (``load_trajectory``,
    ``transitions``) and provenance (``env_kwargs``, ``check_env_kwargs``, ``fingerprint``)."""

    def __init__(self, env_dir: str, video_reader: Callable[[str], np.ndarray]):
        self.env_dir = env_dir
        self.environment = os.path.basename(env_dir)
        self.video_reader = video_reader
        self.env_kwargs = _read_env_kwargs(env_dir, self.environment)

    # ------------------------------------------------------------------ minerl.data's API
    def get_trajectory_names(self) -> list[str]:
        """Trajectory names, sorted (minerl shuffles them; sorted keeps indices into this list stable)."""
        return sorted(name for name in os.listdir(self.env_dir) if not name.startswith(TEMP_PREFIX)
                      and os.path.isfile(os.path.join(self.env_dir, name, NPZ_FILE)))

    def load_data(self, stream_name: str, skip_interval: int = 0,
                  include_metadata: bool = False) -> Iterator[list]:
        """Yield ``[obs, act, reward, next_obs, done]`` (+ ``[metadata]``) per step, as minerl does, with obs
        ``{"pov", "vector"}`` and act ``{"vector"}``; ``done`` is True on the last step. minerl accepts
        ``skip_interval`` and ignores it; here it yields every ``(skip_interval + 1)``-th step."""
        traj = self.load_trajectory(stream_name)
        for t in range(0, len(traj), skip_interval + 1):
            step = [{"pov": traj.pov[t], "vector": traj.obs_vector[t]}, {"vector": traj.action_vector[t]},
                    traj.reward[t], {"pov": traj.pov[t + 1], "vector": traj.obs_vector[t + 1]}, t == len(traj) - 1]
            yield (step + [traj.metadata]) if include_metadata else step

    def batch_iter(self, batch_size: int, seq_len: int, num_epochs: int = -1,
                   seed: int | None = None) -> Iterator[list]:
        """minerl's ``batch_iter``: ``[obs, act, reward, next_obs, done]`` with leading dims (batch_size,
        seq_len). As minerl's ``minibatch_gen``, each batch row runs through whole trajectories in order, the
        next one (in a per-epoch shuffle) joining where one ends (``done`` marks the seam); an epoch ends when
        a row finds no trajectory left, dropping the rest. ``num_epochs=-1`` repeats forever."""
        names = self.get_trajectory_names()
        rng = np.random.default_rng(seed)
        epoch = 0
        while num_epochs < 0 or epoch < num_epochs:
            batches = _minibatches(self._step_arrays([names[i] for i in rng.permutation(len(names))]),
                                   batch_size, seq_len)
            first = next(batches, None)
            if first is None:  # minerl would loop forever yielding nothing
                raise DatasetError(f"{self.env_dir}: {len(names)} trajectories are too few to fill one batch of "
                                   f"{batch_size} rows x {seq_len} steps (each row starts a trajectory)")
            yield first
            yield from batches
            epoch += 1

    # ------------------------------------------------------------------ fast paths for training code
    def load_trajectory(self, stream_name: str, include_pov: bool = True) -> Trajectory:
        """One whole trajectory as arrays, checked: missing files or keys and mismatched lengths raise
        ``DatasetError`` naming the file."""
        directory = os.path.join(self.env_dir, stream_name)
        npz_path, meta_path = os.path.join(directory, NPZ_FILE), os.path.join(directory, METADATA_FILE)
        if not os.path.isfile(npz_path):
            raise DatasetError(f"{npz_path}: missing (no trajectory {stream_name!r} in {self.env_dir})")
        metadata = _read_json(meta_path)
        metadata.setdefault("stream_name", stream_name)
        try:
            with np.load(npz_path) as npz:
                missing = [k for k in (REWARD_KEY, ACTION_KEY, VECTOR_KEY) if k not in npz.files]
                if missing:
                    raise DatasetError(f"{npz_path}: missing keys {missing} (it has {sorted(npz.files)})")
                reward = npz[REWARD_KEY].astype(np.float32)
                if reward.ndim != 1:
                    raise DatasetError(f"{npz_path}: {REWARD_KEY!r} has shape {reward.shape}, expected (N,)")
                steps = len(reward)
                actions = _checked(npz, ACTION_KEY, (steps, 64), steps, npz_path).astype(np.float32)
                vectors = _checked(npz, VECTOR_KEY, (steps + 1, 64), steps, npz_path).astype(np.float32)
                pov = None
                if include_pov and POV_KEY in npz.files:
                    pov = _checked(npz, POV_KEY, (steps + 1, 64, 64, 3), steps, npz_path)
        except DatasetError:
            raise
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:  # not an npz, or damaged
            raise DatasetError(f"{npz_path}: cannot read ({err})") from err
        if include_pov and pov is None:
            pov = self._video_pov(directory, steps + 1, metadata)
        return Trajectory(pov, vectors, actions, reward, metadata)

    def transitions(self, stream_names: Sequence[str] | None = None,
                    step_range: StepRange | Callable[[Trajectory], StepRange] | None = None,
                    include_pov: bool = False) -> dict[str, np.ndarray]:
        """Concatenated transitions of ``stream_names`` (default: all, in ``get_trajectory_names`` order):
        ``obs_vector``, ``action_vector``, ``reward``, ``next_obs_vector``, ``done`` (the trajectory's last
        step), ``trajectory`` (index into ``stream_names``), ``step``, and ``pov``/``next_pov`` if asked.
        ``step_range`` keeps steps ``[start, stop)`` of each trajectory (slice semantics), or is a callable
        ``Trajectory -> (start, stop)`` (e.g. a phase; its Trajectory has no pov unless ``include_pov``).
        One trajectory is loaded at a time and only the kept slices are held."""
        names = self.get_trajectory_names() if stream_names is None else list(stream_names)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in _TRANSITION_SHAPES}
        for index, name in enumerate(names):
            traj = self.load_trajectory(name, include_pov=include_pov)
            bounds = step_range(traj) if callable(step_range) else step_range or (None, None)
            start, stop, _ = slice(*bounds).indices(len(traj))
            if stop <= start:
                continue
            rows = {"obs_vector": traj.obs_vector[start:stop], "action_vector": traj.action_vector[start:stop],
                    "reward": traj.reward[start:stop], "next_obs_vector": traj.obs_vector[start + 1:stop + 1],
                    "done": np.arange(start, stop) == len(traj) - 1,
                    "trajectory": np.full(stop - start, index, dtype=np.int64),
                    "step": np.arange(start, stop, dtype=np.int64)}
            if include_pov:
                rows.update(pov=traj.pov[start:stop], next_pov=traj.pov[start + 1:stop + 1])
            for key, value in rows.items():
                parts[key].append(value.copy())  # a copy, so the trajectory itself can be freed
        keys = [k for k in _TRANSITION_SHAPES if include_pov or "pov" not in k]
        return {k: np.concatenate(parts[k]) if parts[k] else np.zeros((0, *_TRANSITION_SHAPES[k][0]),
                                                                      _TRANSITION_SHAPES[k][1]) for k in keys}

    # ------------------------------------------------------------------ provenance
    def check_env_kwargs(self, env_id: str | None = None, obf_key: int | None = None,
                         texture_key: int | None = None) -> None:
        """Raise ``DatasetError`` (naming dataset.json) if an env built with these arguments would not match
        the data: real MineRL data against a mineworld env or the reverse, or another obf_key or texture_key.
        Arguments left None are not checked."""
        source = os.path.join(self.env_dir, DATASET_FILE)
        recorded = self.env_kwargs
        if env_id is not None and is_minerl_id(env_id) != is_minerl_id(recorded["env_id"]):
            raise DatasetError(f"{source}: the data is from {recorded['env_id']}, whose observations and actions "
                               f"do not match {env_id}'s; build the env from pipeline.env_kwargs")
        for key, value in (("obf_key", obf_key), ("texture_key", texture_key)):
            if value is None:
                continue
            if key not in recorded:
                raise DatasetError(f"{source} is absent: real MineRL data records no {key} and matches only "
                                   f"MineRL's own envs, not {key}={value}")
            if recorded[key] != value:
                raise DatasetError(f"{source}: the data was made with {key}={recorded[key]}, but the env asks "
                                   f"for {key}={value}; build the env from pipeline.env_kwargs, or write data "
                                   f"with python -m mineworld.demos --{key.replace('_', '-')} {value}")

    def fingerprint(self) -> str:
        """A stable sha256 of the dataset: environment, made-with env kwargs, trajectory names and file sizes
        (not paths or times, so a copied dataset keeps its fingerprint)."""
        listing = []
        for name in self.get_trajectory_names():
            directory = os.path.join(self.env_dir, name)
            sizes = {f: os.path.getsize(os.path.join(directory, f)) for f in sorted(os.listdir(directory))}
            listing.append([name, sizes])
        blob = json.dumps([self.environment, self.env_kwargs, listing], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    # ------------------------------------------------------------------ internals
    def _video_pov(self, directory: str, num_states: int, metadata: dict) -> np.ndarray:
        video_path = os.path.join(directory, VIDEO_FILE)
        if not os.path.isfile(video_path):
            raise DatasetError(f"{directory}: no pov: {NPZ_FILE} has no {POV_KEY!r} and there is no {VIDEO_FILE}")
        if "true_video_frame_count" not in metadata:
            raise DatasetError(f"{os.path.join(directory, METADATA_FILE)}: no 'true_video_frame_count', needed to "
                               f"align {VIDEO_FILE} with the states")
        return align_frames(self.video_reader(video_path), num_states, int(metadata["true_video_frame_count"]),
                            video_path)

    def _step_arrays(self, names: Sequence[str]) -> Iterator[dict[str, np.ndarray]]:
        for name in names:
            traj = self.load_trajectory(name)
            yield {"obs/pov": traj.pov[:-1], "obs/vector": traj.obs_vector[:-1], "act/vector": traj.action_vector,
                   "reward": traj.reward, "next_obs/pov": traj.pov[1:], "next_obs/vector": traj.obs_vector[1:],
                   "done": np.arange(len(traj)) == len(traj) - 1}


_TRANSITION_SHAPES = {"obs_vector": ((64,), np.float32), "action_vector": ((64,), np.float32),
                      "reward": ((), np.float32), "next_obs_vector": ((64,), np.float32), "done": ((), bool),
                      "trajectory": ((), np.int64), "step": ((), np.int64),
                      "pov": ((64, 64, 3), np.uint8), "next_pov": ((64, 64, 3), np.uint8)}


def _minibatches(trajectories: Iterator[dict[str, np.ndarray]], batch_size: int,
                 seq_len: int) -> Iterator[list]:
    """minerl's ``minibatch_gen`` over flat step-array dicts: each row a queue of trajectory pieces."""
    rows: list[list[dict[str, np.ndarray]]] = []
    for _ in range(batch_size):
        first = next(trajectories, None)
        if first is None:
            return
        rows.append([first])
    while True:
        taken = []
        for row in rows:
            while sum(len(piece["reward"]) for piece in row) < seq_len:
                more = next(trajectories, None)
                if more is None:
                    return
                row.append(more)
            pieces, need = [], seq_len
            while need:
                head = row[0]
                k = min(need, len(head["reward"]))
                pieces.append({key: v[:k] for key, v in head.items()})
                if k == len(head["reward"]):
                    row.pop(0)
                else:
                    row[0] = {key: v[k:] for key, v in head.items()}
                need -= k
            taken.append({key: np.concatenate([p[key] for p in pieces]) for key in head})
        flat = {key: np.stack([t[key] for t in taken]) for key in taken[0]}
        yield [{"pov": flat["obs/pov"], "vector": flat["obs/vector"]}, {"vector": flat["act/vector"]},
               flat["reward"], {"pov": flat["next_obs/pov"], "vector": flat["next_obs/vector"]}, flat["done"]]


def align_frames(frames: np.ndarray, num_states: int, true_video_frame_count: int, path: str) -> np.ndarray:
    """MineRL's video alignment (``minerl/data/data_pipeline.py``, ``_load_data_pyfunc``): a recording starts
    with frames of the client loading, so state t is frame ``true_video_frame_count - num_states + t``, and
    frames past ``true_video_frame_count`` are ignored; then, as minerl does, the final state's frame is
    replaced by the one before it."""
    start = true_video_frame_count - num_states
    if start < 0 or len(frames) < true_video_frame_count:
        raise DatasetError(f"{path}: {len(frames)} frames, true_video_frame_count={true_video_frame_count}, but "
                           f"{num_states} states need at least {num_states} frames and all of the counted ones")
    pov = np.array(frames[start:true_video_frame_count], dtype=np.uint8)
    if num_states > 1:
        pov[-1] = pov[-2]
    return pov


def read_video(path: str) -> np.ndarray:
    """Decode an mp4 to (T, H, W, 3) uint8 RGB frames with OpenCV, as minerl does (the optional extra)."""
    try:
        import cv2  # optional: only real MineRL data needs it
    except ImportError:
        raise DatasetError(f"{path}: real MineRL data keeps its pov in {VIDEO_FILE}, and reading it needs "
                           f"OpenCV, which is not installed: {VIDEO_EXTRA}") from None
    capture = cv2.VideoCapture(path)
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    capture.release()
    if not frames:
        raise DatasetError(f"{path}: OpenCV decoded no frames")
    return np.stack(frames)


def _read_env_kwargs(env_dir: str, environment: str) -> dict[str, Any]:
    path = os.path.join(env_dir, DATASET_FILE)
    if not os.path.exists(path):  # real MineRL data: made by MineRL's own env, whose id is the directory's
        return {"env_id": environment}
    info = _read_json(path)
    missing = [k for k in ("env_id", "obf_key", "texture_key") if k not in info]
    if missing:
        raise DatasetError(f"{path}: missing keys {missing}")
    return {k: info[k] for k in ("env_id", "obf_key", "texture_key")}


def _read_json(path: str) -> dict[str, Any]:
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: cannot read ({err})") from err


def _checked(npz, key: str, shape: tuple[int, ...], steps: int, path: str) -> np.ndarray:
    array = npz[key]
    if array.shape != shape:
        raise DatasetError(f"{path}: {key!r} has shape {array.shape}, expected {shape} for "
                           f"len({REWARD_KEY!r}) = {steps} steps")
    return array


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Write through ``write(temp_path)`` into a temp file beside ``path``, then rename it into place, so a
    reader never sees a half-written file. The temp's name is hidden (a dot-name), so dataset readers skip it.
    The one atomic file write of the project: datasets, codebooks, checkpoints, metrics, pictures."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f"{TEMP_WRITE_PREFIX}{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
