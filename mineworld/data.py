"""``mineworld.data``: minerl 0.3.7's dataset API (``minerl.data``) over MineRL's on-disk layout,
plus fast paths.

Layout, MineRL's (data version 3): ``DATA_ROOT/VERSION`` (the text ``3``) and
``DATA_ROOT/<MineRL env name>/v3_<trajectory>/{rendered.npz, metadata.json[,
recording.mp4]}``. rendered.npz holds MineRL's flattened keys: ``reward`` (N,), ``action$...`` (N
rows each) and ``observation$...`` (N+1 rows each): ``action$vector`` / ``observation$vector`` (64,)
in the VectorObf datasets, and in the raw ones ``action$forward`` ... ``action$camera`` and the
enums (``action$craft``, ...) as item names, and ``observation$inventory$<item>`` and
``observation$equipped_items.mainhand.{type, damage, maxDamage}``. Data written by
``python -m mineworld.demos`` also keeps the pov as ``observation$pov`` (N+1, 64, 64, 3) uint8 (the
fast path, read first); real MineRL data keeps it in recording.mp4 only, read here with MineRL's
frame alignment (``align_frames``) when the optional video reader is installed
(``pip install -r requirements-minerl.txt``). metadata.json has MineRL's fields and types
(``success`` is the string ``"True"`` or ``"False"``, ``true_video_frame_count``, ...). mineworld's
writer also leaves ``DATA_ROOT/<env>/dataset.json``, what the data was made with, so consumers can
build the matching env from the data alone (``pipeline.env_kwargs``) and refuse a mismatched one
(``pipeline.check_env_kwargs``). Data in mineworld's earlier layout (no VERSION file, no ``v3_``
prefix) reads the same.

Every problem with the files raises ``DatasetError`` naming the file. Content is checked, not only
existence: the arrays' shapes and dtypes (pov uint8), finite values, and, where the writer recorded
them in metadata.json (``mineworld.demos`` does; real MineRL data does not), rendered.npz's byte
count and sha256.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import warnings
import zipfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import gymnasium
import numpy as np

from mineworld.envs import (
    obf_action_space,
    obf_observation_space,
    raw_action_space,
    raw_observation_space,
)
from mineworld.minerl_compat import is_minerl_id
from mineworld.rules import TASKS

# mineworld id -> MineRL dataset name, VectorObf and raw, for every task.
MINERL_NAMES = {
    f"mineworld/{task}{suffix}-v0": f"MineRL{task}{suffix}-v0"
    for suffix in ("VectorObf", "")
    for task in TASKS
}
DATA_VERSION, FILE_PREFIX, VERSION_FILE = 3, "v3_", "VERSION"  # minerl.data.version's scheme
NPZ_FILE, METADATA_FILE, VIDEO_FILE, DATASET_FILE = (
    "rendered.npz",
    "metadata.json",
    "recording.mp4",
    "dataset.json",
)
REWARD_KEY, ACTION_KEY, VECTOR_KEY, POV_KEY = (
    "reward",
    "action$vector",
    "observation$vector",
    "observation$pov",
)
# writers build trajectories in hidden dirs and rename them into place; readers skip these
TEMP_PREFIX = "."
TEMP_WRITE_PREFIX = ".tmp-"  # atomic_write's temp files, cleaned up by writers that find them stale
VIDEO_EXTRA = "pip install -r requirements-minerl.txt"
# metadata.json, mineworld's writer
NPZ_SHA256_KEY, NPZ_BYTES_KEY = "rendered_npz_sha256", "rendered_npz_bytes"

StepRange = tuple[int | None, int | None]


class DatasetError(ValueError):
    """A dataset file is missing, malformed or does not match what was asked for; the message names
    it."""


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """A data root or dataset directory that does not exist: a FileNotFoundError too, as minerl
    raises."""


class DatasetVersionError(DatasetError, RuntimeError):
    """The VERSION file names another data version: a RuntimeError too, as minerl raises."""


@dataclass
class Trajectory:
    """One whole demonstration, N steps: the obs arrays have N+1 rows (the last is the final
    observation). ``pov`` is None when loaded with ``include_pov=False``."""

    pov: np.ndarray | None  # (N+1, 64, 64, 3) uint8
    obs_vector: np.ndarray  # (N+1, 64) float32
    action_vector: np.ndarray  # (N, 64) float32
    reward: np.ndarray  # (N,) float32
    metadata: dict[str, Any]

    def __len__(self) -> int:
        return len(self.reward)


def minerl_name(environment: str) -> str:
    """``mineworld/ObtainDiamondVectorObf-v0`` or ``MineRLObtainDiamondVectorObf-v0`` -> the MineRL
    name."""
    if environment in MINERL_NAMES.values():
        return environment
    if environment in MINERL_NAMES:
        return MINERL_NAMES[environment]
    raise ValueError(
        f"unknown dataset environment {environment!r}; use one of {sorted(MINERL_NAMES.values())} "
        f"or {sorted(MINERL_NAMES)}"
    )


def make(
    environment: str | None = None,
    data_dir: str | os.PathLike | None = None,
    num_workers: int = 4,
    worker_batch_size: int = 32,
    minimum_size_to_dequeue: int = 32,
    force_download: bool = False,
    *,
    video_reader: Callable[[str], np.ndarray] | None = None,
) -> DataPipeline:
    """``minerl.data.make``, same arguments in the same order: the dataset of ``environment`` under
    ``data_dir``, else ``$MINERL_DATA_ROOT``. ``num_workers``, ``worker_batch_size`` and
    ``minimum_size_to_dequeue`` are checked and kept (loading is synchronous here);
    ``force_download`` with no data there raises ``download``'s error.
    ``video_reader(path) -> (T, 64, 64, 3) uint8 RGB frames`` decodes recording.mp4 (real MineRL
    data only); the default needs the optional extra."""
    if environment is None:
        raise ValueError(
            f"make(environment=None): name a dataset, one of {sorted(MINERL_NAMES.values())}"
        )
    name = minerl_name(environment)
    root = data_dir if data_dir is not None else os.environ.get("MINERL_DATA_ROOT") or None
    if force_download and (root is None or not os.path.isdir(root)):
        download(root)
    if root is None:
        raise DatasetError(
            "no data_dir given and $MINERL_DATA_ROOT is not set; pass data_dir or export "
            "MINERL_DATA_ROOT=DIR (write a dataset with: python -m mineworld.demos --out DIR)"
        )
    root = os.fspath(root)
    if not os.path.isdir(root):
        raise DatasetNotFoundError(
            f"{root}: no such data directory (write a dataset there with: python -m "
            f"mineworld.demos --out {root})"
        )
    check_version(root)
    env_dir = os.path.join(root, name)
    if not os.path.isdir(env_dir):
        raise DatasetNotFoundError(
            f"{env_dir}: no dataset directory for {environment} (data root holds: "
            f"{sorted(os.listdir(root))})"
        )
    return DataPipeline(
        env_dir,
        name,
        num_workers,
        worker_batch_size,
        minimum_size_to_dequeue,
        video_reader=video_reader,
    )


def download(
    directory: str | os.PathLike | None = None,
    resolution: str = "low",
    texture_pack: int = 0,
    update_environment_variables: bool = True,
    disable_cache: bool = False,
    experiment: str | None = None,
    minimal: bool = False,
) -> NoReturn:
    """``minerl.data.download``'s signature. There is nothing to download for mineworld, whose
    demonstrations are made locally, so this always raises ``DatasetError`` saying how to write
    them."""
    where = directory or os.environ.get("MINERL_DATA_ROOT") or "DIR"
    raise DatasetError(
        f"mineworld.data.download({where!r}): mineworld's dataset is not downloaded but written "
        f"by its demonstrator: python -m mineworld.demos --out {where} (real MineRL data is "
        f"downloaded with minerl itself: python -m minerl.data.download)"
    )


def check_version(root: str) -> None:
    """minerl's ``assert_version``: a VERSION file, where present, must say version 3. Without one,
    the data is mineworld's earlier layout (or MineRL's without the marker) and is read as it is."""
    path = os.path.join(root, VERSION_FILE)
    if not os.path.exists(path):
        return
    text = Path(path).read_text().strip()
    if text != str(DATA_VERSION):
        raise DatasetVersionError(
            f"{path}: data version {text!r}, but this reader reads version {DATA_VERSION} "
            f"(rewrite it with python -m mineworld.demos --out DIR)"
        )


class DataPipeline:
    """The trajectories of one environment: ``minerl.data.DataPipeline`` (``data_dir``,
    ``environment``, ``spec``, ``observation_space``, ``action_space``, ``get_trajectory_names``,
    ``load_data``, ``batch_iter``, ``_get_all_valid_recordings``) plus whole-array access for
    training code (``load_trajectory``, ``transitions``) and provenance (``env_kwargs``,
    ``check_env_kwargs``, ``fingerprint``). The spaces and spec are those of the mineworld env of
    the dataset's task."""

    def __init__(
        self,
        data_directory: str | os.PathLike,
        environment: str,
        num_workers: int = 4,
        worker_batch_size: int = 32,
        min_size_to_dequeue: int = 32,
        random_seed: int = 42,
        *,
        video_reader: Callable[[str], np.ndarray] | None = None,
    ):
        for argument, value in (
            ("num_workers", num_workers),
            ("worker_batch_size", worker_batch_size),
            ("minimum_size_to_dequeue", min_size_to_dequeue),
        ):
            _check_positive(argument, value)
        self.data_dir = os.fspath(data_directory)
        self.environment = minerl_name(environment)
        self.number_of_workers, self.worker_batch_size, self.size_to_dequeue = (
            num_workers,
            worker_batch_size,
            min_size_to_dequeue,
        )
        self.seed = random_seed
        self.video_reader = video_reader or read_video
        self.env_kwargs = _read_env_kwargs(self.data_dir, self.environment)
        self.obfuscated = self.environment.endswith("VectorObf-v0")
        self._env_id = {v: k for k, v in MINERL_NAMES.items()}[self.environment]

    @property
    def spec(self) -> gymnasium.envs.registration.EnvSpec:
        """The gymnasium spec of the mineworld env of this dataset's task (minerl gives its own
        EnvSpec)."""
        return gymnasium.spec(self._env_id)

    @property
    def observation_space(self) -> gymnasium.spaces.Dict:
        return obf_observation_space() if self.obfuscated else raw_observation_space()

    @property
    def action_space(self) -> gymnasium.spaces.Dict:
        return obf_action_space() if self.obfuscated else raw_action_space()

    # ----------------------------------------------------------------- minerl.data's API
    def get_trajectory_names(self) -> list[str]:
        """Trajectory names, sorted (minerl shuffles them; sorted keeps indices into this list
        stable)."""
        return [os.path.basename(path) for path in self._get_all_valid_recordings(self.data_dir)]

    @staticmethod
    def _get_all_valid_recordings(path: str | os.PathLike) -> list[str]:
        """minerl's: every directory under ``path`` holding a recording, as paths, here sorted. A
        recording is a rendered.npz (minerl also wants recording.mp4 beside it; here the pov may be
        in the npz instead)."""
        path = os.fspath(path)
        if not os.path.isdir(path):
            raise DatasetNotFoundError(f"{path}: no such dataset directory")
        found = []
        for directory, subdirs, files in os.walk(path):
            subdirs[:] = [d for d in subdirs if not d.startswith(TEMP_PREFIX)]
            if NPZ_FILE in files and directory != path:
                found.append(directory)
        return sorted(found)

    def load_data(
        self, stream_name: str, skip_interval: int = 0, include_metadata: bool = False
    ) -> Iterator[list]:
        """Yield ``[obs, act, reward, next_obs, done]`` (+ ``[metadata]``) per step, as minerl does:
        obs and act are the npz's ``observation$`` / ``action$`` keys unflattened at ``$``
        (``{"pov", "vector"}`` and ``{"vector"}`` in the VectorObf datasets), ``done`` is True on
        the last step. ``stream_name`` is a name from ``get_trajectory_names`` or, as in minerl, a
        path (it holds a ``/``). minerl ignores ``skip_interval``; here it yields every
        ``(skip_interval + 1)``-th step."""
        obs, act, reward, metadata = self._load_streams(stream_name)
        for t in range(0, len(reward), skip_interval + 1):
            step = [
                _tree_row(obs, t),
                _tree_row(act, t),
                reward[t],
                _tree_row(obs, t + 1),
                t == len(reward) - 1,
            ]
            yield (step + [metadata]) if include_metadata else step

    def batch_iter(
        self,
        batch_size: int,
        seq_len: int,
        num_epochs: int = -1,
        preload_buffer_size: int = 2,
        seed: int | None = None,
        include_metadata: bool = False,
    ) -> Iterator[list]:
        """minerl's ``batch_iter``, same arguments in the same order:
        ``[obs, act, reward, next_obs, done]`` with leading dims (batch_size, seq_len). As minerl's
        ``minibatch_gen``, each batch row runs through whole trajectories in order, the next one (in
        a per-epoch shuffle) joining where one ends (``done`` marks the seam); an epoch ends when a
        row finds no trajectory left, dropping the rest. ``num_epochs`` <= 0 repeats forever, as
        minerl's. ``seed`` seeds the shuffles (minerl ignores it). ``preload_buffer_size`` is
        checked and unused (loading is synchronous), and as in minerl no metadata is yielded,
        whatever ``include_metadata`` says (a warning says so: ``load_data`` yields it)."""
        _check_positive("preload_buffer_size", preload_buffer_size)
        if include_metadata:
            warnings.warn(
                "batch_iter yields no metadata, as minerl's; use load_data(name, "
                "include_metadata=True)",
                stacklevel=2,
            )
        names = self.get_trajectory_names()
        rng = np.random.default_rng(seed)
        epoch = 0
        while num_epochs <= 0 or epoch < num_epochs:
            batches = _minibatches(
                self._step_arrays([names[i] for i in rng.permutation(len(names))]),
                batch_size,
                seq_len,
            )
            first = next(batches, None)
            if first is None:  # minerl would loop forever yielding nothing
                raise DatasetError(
                    f"{self.data_dir}: {len(names)} trajectories are too few to fill one batch of "
                    f"{batch_size} rows x {seq_len} steps (each row starts a trajectory)"
                )
            yield first
            yield from batches
            epoch += 1

    def sarsd_iter(
        self,
        num_epochs: int = -1,
        max_sequence_len: int = 32,
        queue_size: int | None = None,
        seed: int | None = None,
        include_metadata: bool = False,
    ) -> NoReturn:
        """Deprecated in minerl 0.3.7, which raises this: use ``batch_iter`` or ``load_data``."""
        raise DeprecationWarning(
            "DataPipeline.sarsd_iter is deprecated (as in minerl 0.3.7): use "
            "DataPipeline.batch_iter(batch_size, seq_len) or load_data(name)"
        )

    def seq_iter(
        self,
        num_epochs: int = -1,
        max_sequence_len: int = 32,
        queue_size: int | None = None,
        seed: int | None = None,
        include_metadata: bool = False,
    ) -> NoReturn:
        """Deprecated in minerl 0.3.7, which raises this: use ``batch_iter`` (another return
        signature)."""
        raise DeprecationWarning(
            "DataPipeline.seq_iter is deprecated (as in minerl 0.3.7): use "
            "DataPipeline.batch_iter(batch_size, seq_len), whose return signature differs"
        )

    # ----------------------------------------------------------------- fast paths for training code
    def load_trajectory(self, stream_name: str, include_pov: bool = True) -> Trajectory:
        """One whole trajectory of a VectorObf dataset as arrays, checked: missing files or keys and
        mismatched lengths raise ``DatasetError`` naming the file."""
        directory, npz_path, metadata = self._locate(stream_name)
        required = (REWARD_KEY, ACTION_KEY, VECTOR_KEY)
        files, arrays = _read_npz(
            npz_path, lambda key: key in required or include_pov and key == POV_KEY, metadata
        )
        missing = [k for k in required if k not in arrays]
        if missing:
            raw = (
                ""
                if self.obfuscated
                else "; a raw dataset has no vectors: read it with load_data or batch_iter"
            )
            raise DatasetError(f"{npz_path}: missing keys {missing} (it has {sorted(files)}){raw}")
        reward = _reward(arrays, npz_path)
        steps = len(reward)
        actions = _checked(arrays, ACTION_KEY, (steps, 64), steps, npz_path).astype(np.float32)
        vectors = _checked(arrays, VECTOR_KEY, (steps + 1, 64), steps, npz_path).astype(np.float32)
        pov = None
        if include_pov:
            pov = (
                _checked(arrays, POV_KEY, (steps + 1, 64, 64, 3), steps, npz_path)
                if POV_KEY in arrays
                else self._video_pov(directory, steps + 1, metadata)
            )
        return Trajectory(pov, vectors, actions, reward, metadata)

    def transitions(
        self,
        stream_names: Sequence[str] | None = None,
        step_range: StepRange | Callable[[Trajectory], StepRange] | None = None,
        include_pov: bool = False,
    ) -> dict[str, np.ndarray]:
        """Concatenated transitions of ``stream_names`` (default: all, in ``get_trajectory_names``
        order): ``obs_vector``, ``action_vector``, ``reward``, ``next_obs_vector``, ``done`` (the
        trajectory's last step), ``trajectory`` (index into ``stream_names``), ``step``, and
        ``pov``/``next_pov`` if asked. ``step_range`` keeps steps ``[start, stop)`` of each
        trajectory (slice semantics), or is a callable ``Trajectory -> (start, stop)`` (e.g. a
        phase; its Trajectory has no pov unless ``include_pov``). One trajectory is loaded at a time
        and only the kept slices are held."""
        names = self.get_trajectory_names() if stream_names is None else list(stream_names)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in _TRANSITION_SHAPES}
        for index, name in enumerate(names):
            traj = self.load_trajectory(name, include_pov=include_pov)
            bounds = step_range(traj) if callable(step_range) else step_range or (None, None)
            start, stop, _ = slice(*bounds).indices(len(traj))
            if stop <= start:
                continue
            rows = {
                "obs_vector": traj.obs_vector[start:stop],
                "action_vector": traj.action_vector[start:stop],
                "reward": traj.reward[start:stop],
                "next_obs_vector": traj.obs_vector[start + 1 : stop + 1],
                "done": np.arange(start, stop) == len(traj) - 1,
                "trajectory": np.full(stop - start, index, dtype=np.int64),
                "step": np.arange(start, stop, dtype=np.int64),
            }
            if include_pov:
                rows.update(pov=traj.pov[start:stop], next_pov=traj.pov[start + 1 : stop + 1])
            for key, value in rows.items():
                parts[key].append(value.copy())  # a copy, so the trajectory itself can be freed
        keys = [k for k in _TRANSITION_SHAPES if include_pov or "pov" not in k]
        return {
            k: np.concatenate(parts[k])
            if parts[k]
            else np.zeros((0, *_TRANSITION_SHAPES[k][0]), _TRANSITION_SHAPES[k][1])
            for k in keys
        }

    # ----------------------------------------------------------------- provenance
    def check_env_kwargs(
        self, env_id: str | None = None, obf_key: int | None = None, texture_key: int | None = None
    ) -> None:
        """Raise ``DatasetError`` (naming dataset.json) if an env built with these arguments would
        not match the data: real MineRL data against a mineworld env or the reverse, or another
        obf_key or texture_key. Arguments left None are not checked."""
        source = os.path.join(self.data_dir, DATASET_FILE)
        recorded = self.env_kwargs
        if env_id is not None and is_minerl_id(env_id) != is_minerl_id(recorded["env_id"]):
            raise DatasetError(
                f"{source}: the data is from {recorded['env_id']}, whose observations and actions "
                f"do not match {env_id}'s; build the env from pipeline.env_kwargs"
            )
        for key, value in (("obf_key", obf_key), ("texture_key", texture_key)):
            if value is None:
                continue
            if key not in recorded:
                raise DatasetError(
                    f"{source} is absent: real MineRL data records no {key} and matches only "
                    f"MineRL's own envs, not {key}={value}"
                )
            if recorded[key] != value:
                raise DatasetError(
                    f"{source}: the data was made with {key}={recorded[key]}, but the env asks "
                    f"for {key}={value}; build the env from pipeline.env_kwargs, or write data "
                    f"with python -m mineworld.demos --{key.replace('_', '-')} {value}"
                )

    def fingerprint(self) -> str:
        """A stable sha256 of the dataset: environment, made-with env kwargs, trajectory names and
        file sizes (not paths or times, so a copied dataset keeps its fingerprint)."""
        listing = []
        for name in self.get_trajectory_names():
            directory = os.path.join(self.data_dir, name)
            sizes = {
                f: os.path.getsize(os.path.join(directory, f))
                for f in sorted(os.listdir(directory))
            }
            _check_recorded_size(directory, sizes.get(NPZ_FILE))
            listing.append([name, sizes])
        blob = json.dumps([self.environment, self.env_kwargs, listing], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    # ----------------------------------------------------------------- internals
    def _locate(self, stream_name: str) -> tuple[str, str, dict[str, Any]]:
        """A trajectory's directory (``stream_name`` is a name, or as in minerl a path), npz path
        and metadata."""
        name = os.fspath(stream_name)
        directory = name if "/" in name else os.path.join(self.data_dir, name)
        npz_path = os.path.join(directory, NPZ_FILE)
        if not os.path.isfile(npz_path):
            raise DatasetError(f"{npz_path}: missing (no trajectory {name!r} in {self.data_dir})")
        metadata = _read_json(os.path.join(directory, METADATA_FILE))
        metadata.setdefault("stream_name", os.path.basename(directory))
        return directory, npz_path, metadata

    def _load_streams(
        self, stream_name: str
    ) -> tuple[dict[str, Any], dict[str, Any], np.ndarray, dict]:
        """minerl's reading of one trajectory, any dataset: (obs, act, reward, metadata), obs and
        act the npz's ``observation$`` (N+1 rows) and ``action$`` (N rows) keys unflattened at
        ``$``, the pov from the npz (mineworld's fast path) or else from recording.mp4 (real MineRL
        data)."""
        directory, npz_path, metadata = self._locate(stream_name)
        _, arrays = _read_npz(
            npz_path,
            lambda key: key == REWARD_KEY or key.startswith(("action$", "observation$")),
            metadata,
        )
        reward = _reward(arrays, npz_path)
        del arrays[REWARD_KEY]
        steps = len(reward)
        for key, value in arrays.items():
            rows = steps if key.startswith("action$") else steps + 1
            if value.shape[:1] != (rows,):
                raise DatasetError(
                    f"{npz_path}: {key!r} has shape {value.shape}, expected {rows} rows for "
                    f"len({REWARD_KEY!r}) = {steps} steps"
                )
        if POV_KEY in arrays:
            _checked(arrays, POV_KEY, (steps + 1, 64, 64, 3), steps, npz_path)
        else:
            arrays[POV_KEY] = self._video_pov(directory, steps + 1, metadata)
        streams = _unflatten(arrays)
        return streams["observation"], streams.get("action", {}), reward, metadata

    def _video_pov(self, directory: str, num_states: int, metadata: dict) -> np.ndarray:
        video_path = os.path.join(directory, VIDEO_FILE)
        if not os.path.isfile(video_path):
            raise DatasetError(
                f"{directory}: no pov: {NPZ_FILE} has no {POV_KEY!r} and there is no {VIDEO_FILE}"
            )
        if "true_video_frame_count" not in metadata:
            raise DatasetError(
                f"{os.path.join(directory, METADATA_FILE)}: no 'true_video_frame_count', needed to "
                f"align {VIDEO_FILE} with the states"
            )
        return align_frames(
            self.video_reader(video_path),
            num_states,
            int(metadata["true_video_frame_count"]),
            video_path,
        )

    def _step_arrays(self, names: Sequence[str]) -> Iterator[dict[str, np.ndarray]]:
        """Each trajectory's steps as one flat dict: ``obs$...``, ``act$...``, ``next_obs$...``,
        reward, done."""
        for name in names:
            obs, act, reward, _ = self._load_streams(name)
            steps = {"reward": reward, "done": np.arange(len(reward)) == len(reward) - 1}
            for key, value in _leaves(obs):
                steps[f"obs${key}"], steps[f"next_obs${key}"] = value[:-1], value[1:]
            steps.update((f"act${key}", value) for key, value in _leaves(act))
            yield steps


_TRANSITION_SHAPES = {
    "obs_vector": ((64,), np.float32),
    "action_vector": ((64,), np.float32),
    "reward": ((), np.float32),
    "next_obs_vector": ((64,), np.float32),
    "done": ((), bool),
    "trajectory": ((), np.int64),
    "step": ((), np.int64),
    "pov": ((64, 64, 3), np.uint8),
    "next_pov": ((64, 64, 3), np.uint8),
}


def _minibatches(
    trajectories: Iterator[dict[str, np.ndarray]], batch_size: int, seq_len: int
) -> Iterator[list]:
    """minerl's ``minibatch_gen`` over flat step-array dicts: each row a queue of trajectory
    pieces."""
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
        batch = _unflatten({key: np.stack([t[key] for t in taken]) for key in taken[0]})
        yield [
            batch["obs"],
            batch.get("act", {}),
            batch["reward"],
            batch["next_obs"],
            batch["done"],
        ]


def _unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """minerl's ``unflatten``: ``{"a$b": x}`` -> ``{"a": {"b": x}}`` (only ``$`` splits, as
    minerl's)."""
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split("$")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def _leaves(tree: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}$")
        else:
            yield f"{prefix}{key}", value


def _tree_row(tree: dict[str, Any], t: int) -> dict[str, Any]:
    return {k: _tree_row(v, t) if isinstance(v, dict) else v[t] for k, v in tree.items()}


def align_frames(
    frames: np.ndarray, num_states: int, true_video_frame_count: int, path: str
) -> np.ndarray:
    """MineRL's video alignment (``minerl/data/data_pipeline.py``, ``_load_data_pyfunc``): a
    recording starts with frames of the client loading, so state t is frame
    ``true_video_frame_count - num_states + t``, and frames past ``true_video_frame_count`` are
    ignored; then, as minerl does, the final state's frame is replaced by the one before it."""
    start = true_video_frame_count - num_states
    if start < 0 or len(frames) < true_video_frame_count:
        raise DatasetError(
            f"{path}: {len(frames)} frames, true_video_frame_count={true_video_frame_count}, but "
            f"{num_states} states need at least {num_states} frames and all of the counted ones"
        )
    pov = np.array(frames[start:true_video_frame_count], dtype=np.uint8)
    if num_states > 1:
        pov[-1] = pov[-2]
    return pov


def read_video(path: str) -> np.ndarray:
    """Decode an mp4 to (T, H, W, 3) uint8 RGB frames with OpenCV, as minerl does (the optional
    extra)."""
    cv2 = import_opencv(f"{path}: real MineRL data keeps its pov in {VIDEO_FILE}, and reading it")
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


def import_opencv(what: str) -> Any:
    """The cv2 module (the optional video extra), or a DatasetError saying that ``what`` needs
    it."""
    try:
        import cv2  # optional: only recording.mp4 needs it
    except ImportError:
        raise DatasetError(f"{what} needs OpenCV, which is not installed: {VIDEO_EXTRA}") from None
    return cv2


def _read_env_kwargs(env_dir: str, environment: str) -> dict[str, Any]:
    path = os.path.join(env_dir, DATASET_FILE)
    # real MineRL data: made by MineRL's own env, whose id is the directory's
    if not os.path.exists(path):
        return {"env_id": environment}
    info = _read_json(path)
    missing = [k for k in ("env_id", "obf_key", "texture_key") if k not in info]
    if missing:
        raise DatasetError(f"{path}: missing keys {missing}")
    return {k: info[k] for k in ("env_id", "obf_key", "texture_key")}


def made_with(data_dir: str | os.PathLike, environment: str) -> dict[str, Any] | None:
    """What wrote the mineworld dataset of ``environment`` under ``data_dir`` (its writer and
    dataset seed), for a results file's record; None where nothing says, e.g. real MineRL data,
    whose directories hold no dataset.json."""
    path = os.path.join(data_dir, minerl_name(environment), DATASET_FILE)
    return _read_json(path).get("made_with") if os.path.exists(path) else None


def _read_json(path: str) -> dict[str, Any]:
    try:
        with open(path) as f:
            value = json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: cannot read ({err})") from err
    if not isinstance(value, dict):
        raise DatasetError(f"{path}: holds a JSON {type(value).__name__}, expected an object")
    return value


def _read_npz(
    path: str, wanted: Callable[[str], bool], metadata: dict[str, Any]
) -> tuple[list[str], dict[str, np.ndarray]]:
    """The npz's key names and its arrays whose key is ``wanted``, checked: the file against the
    sha256 its metadata records (if any), every float array finite, the pov uint8. Problems raise
    naming the file."""
    source = _verified_npz(path, metadata)
    try:
        with np.load(source) as npz:
            files, arrays = npz.files, {key: npz[key] for key in npz.files if wanted(key)}
    # not an npz, or damaged
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise DatasetError(f"{path}: cannot read ({err})") from err
    for key, values in arrays.items():
        if values.dtype.kind == "f":
            _check_finite(values, key, path)
    if POV_KEY in arrays and arrays[POV_KEY].dtype != np.uint8:
        raise DatasetError(f"{path}: {POV_KEY!r} is {arrays[POV_KEY].dtype}, expected uint8 RGB")
    return files, arrays


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _verified_npz(npz_path: str, metadata: dict[str, Any]) -> str | io.BytesIO:
    """What ``np.load`` should read: the file itself, or, where metadata.json records its sha256,
    its bytes once they are checked against it (read once, so the check costs no second read)."""
    if NPZ_SHA256_KEY not in metadata:
        return npz_path
    with open(npz_path, "rb") as f:
        blob = f.read()
    if hashlib.sha256(blob).hexdigest() != metadata[NPZ_SHA256_KEY]:
        raise DatasetError(
            f"{npz_path}: damaged ({len(blob)} bytes whose sha256 is not the one metadata.json "
            f"records); rewrite it: python -m mineworld.demos --out <data root> rewrites damaged "
            f"trajectories"
        )
    return io.BytesIO(blob)


def _check_recorded_size(directory: str, size: int | None) -> None:
    """Refuse a rendered.npz whose size is not the one its metadata.json records (a truncated or
    appended file), so a damaged demo is blamed on itself before its changed size changes the
    dataset's fingerprint."""
    meta_path = os.path.join(directory, METADATA_FILE)
    if not os.path.isfile(meta_path):
        return
    recorded = _read_json(meta_path).get(NPZ_BYTES_KEY)
    if recorded is not None and recorded != size:
        raise DatasetError(
            f"{os.path.join(directory, NPZ_FILE)}: damaged ({size} bytes, metadata.json records "
            f"{recorded}); rewrite it: python -m mineworld.demos --out <data root> rewrites "
            "damaged trajectories"
        )


def _check_finite(values: np.ndarray, key: str, path: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))[0])
        raise DatasetError(
            f"{path}: {key!r} has {int(bad.sum())} NaN or infinite values (first in row {row})"
        )


def _reward(arrays: dict[str, np.ndarray], path: str) -> np.ndarray:
    if REWARD_KEY not in arrays:
        raise DatasetError(f"{path}: missing keys [{REWARD_KEY!r}]")
    reward = arrays[REWARD_KEY].astype(np.float32)
    if reward.ndim != 1:
        raise DatasetError(f"{path}: {REWARD_KEY!r} has shape {reward.shape}, expected (N,)")
    return reward


def _check_positive(argument: str, value: Any) -> None:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{argument}={value!r}: expected a positive int")


def _checked(
    arrays: dict[str, np.ndarray], key: str, shape: tuple[int, ...], steps: int, path: str
) -> np.ndarray:
    array = arrays[key]
    if array.shape != shape:
        raise DatasetError(
            f"{path}: {key!r} has shape {array.shape}, expected {shape} for len({REWARD_KEY!r}) = "
            f"{steps} steps"
        )
    return array


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Write through ``write(temp_path)`` into a temp file beside ``path``, then rename it into
    place, so a reader never sees a half-written file. The temp's name is hidden (a dot-name), so
    dataset readers skip it. The one atomic file write of the project: datasets, codebooks,
    checkpoints, metrics, pictures."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f"{TEMP_WRITE_PREFIX}{path.name}.", suffix=".tmp", dir=path.parent
    )
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        # e.g. ENOSPC from a write(): name the file
        if isinstance(err, OSError) and err.filename is None:
            raise OSError(err.errno, err.strerror or str(err), os.fspath(path)) from err
        raise
