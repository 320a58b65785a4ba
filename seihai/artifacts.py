"""Provenance: hashes, seeding, the errors a loader raises, atomic JSON and artifact writes, and
the record of the run (commit, command, CPU, threads, package versions) every file carries."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import random
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
import torch

from mineworld.data import atomic_write

if TYPE_CHECKING:  # only for a type hint: codebooks.py imports this module
    from seihai.codebooks import Codebooks


def hash_strings(parts: list[str]) -> str:
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def hash_arrays(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for key in sorted(arrays):
        value = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}:{value.dtype}:{value.shape}".encode())
        # the array's own bytes, not a copy of them (a rollouts file's povs are gigabytes)
        digest.update(value.reshape(-1).view(np.uint8))
    return digest.hexdigest()[:16]


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (the CPU kernels used here are deterministic: same seed, same
    result)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class ArtifactMismatchError(ValueError):
    """An artifact was made from other data, another obfuscation key or other codebooks than
    expected."""


class CorruptArtifactError(ArtifactMismatchError):
    """An artifact file that cannot be read as one (empty, truncated, garbage, damaged): a mismatch
    with anything, so whatever rebuilds a mismatched artifact rebuilds it too."""


def brief_error(error: BaseException) -> str:
    """A library's error as ``Type: first sentence`` (torch's run to a paragraph)."""
    return f"{type(error).__name__}: {str(error).split('. ')[0][:160]}"


def check_provenance(meta: dict[str, Any], expect: dict[str, Any] | None, path: str | Path) -> None:
    """Refuse ``meta`` unless it agrees with every key of ``expect``, naming each disagreement."""
    wrong = [
        f"{key}: the file has {meta.get(key)!r}, expected {value!r}"
        for key, value in (expect or {}).items()
        if meta.get(key) != value
    ]
    if wrong:
        raise ArtifactMismatchError(
            f"{path} was made for something else ({'; '.join(wrong)}); rebuild it with "
            f"the script that made it ({meta.get('script', 'unknown')})"
        )


def write_json(path: str | Path, value: Any) -> None:
    atomic_write(
        path, lambda tmp: Path(tmp).write_text(json.dumps(value, indent=2, sort_keys=True) + "\n")
    )


def save_rows(
    path: str | Path, rows: dict[str, np.ndarray], meta: dict[str, Any], compress: bool = True
) -> dict[str, Any]:
    """Write a rows file (arrays by name, and ``meta``) atomically as an .npz, compressed unless
    ``compress`` is False (gigabytes of povs compress slowly); returns ``meta`` with the rows'
    fingerprint added."""
    meta = {**meta, "fingerprint": hash_arrays(rows)}
    savez = np.savez_compressed if compress else np.savez

    def write(tmp: str) -> None:
        with open(tmp, "wb") as file:  # a file object: np.savez would add .npz to a name
            savez(file, **rows, meta=json.dumps(meta))

    atomic_write(path, write)
    return meta


def load_rows(
    path: str | Path, keys: tuple[str, ...], made_by: str, missing: str, meta_only: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(rows ``keys``, meta) of a file save_rows wrote (``made_by`` names its writer, ``missing``
    says how to make it); with ``meta_only`` no rows are read. A file that is not one is a
    CorruptArtifactError naming it."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: {missing}")
    try:
        with np.load(path) as blob:
            rows = {} if meta_only else {key: blob[key] for key in keys}
            meta = json.loads(str(blob["meta"]))
    except (KeyError, ValueError, OSError) as err:
        raise CorruptArtifactError(f"{path}: not a rollouts file of {made_by} ({err})") from err
    return rows, meta


def save_artifact(path: str | Path, payload: dict[str, Any], meta: dict[str, Any]) -> None:
    """Save a component's artifact (``payload``: tensors, arrays, state dicts) with its provenance
    ``meta``."""
    atomic_write(path, lambda tmp: torch.save({"meta": meta, "payload": payload}, tmp))


def load_artifact(
    path: str | Path,
    expect: dict[str, Any] | None = None,
    script: str | None = None,
    payload_keys: tuple[str, ...] = (),
    meta_keys: tuple[str, ...] = (),
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Load (payload, meta) of an artifact, refusing it if ``script`` did not make it, ``expect``
    disagrees with its provenance or its payload lacks one of ``payload_keys`` or its meta one of
    ``meta_keys`` (made by an older version of the script)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path} not found: run `python {script or 'the component script'}` first"
        )
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except OSError:
        raise  # a path problem (a directory, no permission), not the file's content
    except Exception as err:  # noqa: BLE001 - unpickling garbage fails in any of a dozen ways
        raise CorruptArtifactError(
            f"{path}: not readable as a checkpoint ({brief_error(err)}); the file is damaged: "
            f"rerun `python {script or 'the component script'}`"
        ) from err
    if not (
        isinstance(blob, dict)
        and isinstance(blob.get("meta"), dict)
        and isinstance(blob.get("payload"), dict)
    ):
        raise CorruptArtifactError(
            f"{path}: not a checkpoint of this project (no meta and payload dicts); rerun "
            f"`python {script or 'the component script'}`"
        )
    meta = blob["meta"]
    if script is not None:
        check_provenance(meta, {"script": script}, path)
    check_provenance(meta, expect, path)
    missing = [key for key in payload_keys if key not in blob["payload"]]
    missing += [key for key in meta_keys if key not in meta]
    if missing:
        raise ArtifactMismatchError(
            f"{path} lacks {missing}: an older {meta.get('script')} made it; rerun it"
        )
    return blob["payload"], meta


def cpu_model() -> str:
    """lscpu's "Model name" (platform.processor() where there is no lscpu)."""
    try:
        lines = subprocess.run(
            ["lscpu"], capture_output=True, text=True, check=True
        ).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown"
    return next(
        (line.split(":", 1)[1].strip() for line in lines if line.startswith("Model name")),
        "unknown",
    )


def git_commit() -> str:
    """The project's commit, with ``+changes`` where tracked files differ from it ("unknown"
    outside a git checkout)."""
    here = str(Path(__file__).resolve().parent)
    try:
        commit = subprocess.run(
            ["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+changes" if dirty else "")


def run_record(threads: int) -> dict[str, Any]:
    """What a results file records of its run: the commit, the full command, the CPU model, the
    torch threads and the package versions."""
    import sklearn  # only for its version

    return {
        "commit": git_commit(),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "cpu_model": cpu_model(),
        "nproc": os.cpu_count(),
        "threads": threads,
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "numpy": np.__version__,
            "gymnasium": gymnasium.__version__,
            "scikit-learn": sklearn.__version__,
        },
    }


def provenance(
    script: str, args: Any, codebooks: Codebooks | None = None, **extra: Any
) -> dict[str, Any]:
    """What made an artifact: the script, its flags and seed, the obfuscation key, data and codebook
    fingerprints (from the codebooks it was built on) and anything in ``extra``."""
    meta = {
        "script": script,
        "flags": {k: v for k, v in vars(args).items()},
        "seed": int(args.seed),
    }
    if codebooks is not None:
        for key in (
            "obf_key",
            "texture_key",
            "data_fingerprint",
            "codebook_fingerprint",
            "log_threshold",
            "stone_threshold",
        ):
            meta[key] = codebooks.meta[key]
    meta.update(extra)
    return meta
