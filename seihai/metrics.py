"""The run metrics every script streams while it runs (``MetricsWriter``: CleanRL's
``add_scalar``), their reader, and a learning curve of episodes binned by env frames."""

from __future__ import annotations

import atexit
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

METRICS_FILE = "metrics.jsonl"


class MetricsWriter:
    """CleanRL's ``writer.add_scalar(tag, value, global_step)`` into ``run_dir``
    (``runs/<run_name>``).

    Every scalar is appended to ``metrics.jsonl`` as one line, flushed at once, so an interrupted
    run leaves a readable curve up to its last step; where ``tensorboard`` is installed
    (requirements-viz.txt) the same scalars also go to TensorBoard event files in the same directory
    (``tensorboard --logdir runs``). Each run first appends a header line holding its ``config``
    (the flags); a rerun into the same directory appends after it, and ``read_metrics`` returns the
    last run's scalars. Closed at exit if not before."""

    def __init__(self, run_dir: str | Path, config: dict[str, Any] | None = None):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.lines = open(self.run_dir / METRICS_FILE, "a", encoding="utf-8")
        self._append({"run_start": time.time(), "config": config or {}})
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is an optional extra; the JSONL file is always written
            self.tensorboard = None
        else:
            self.tensorboard = SummaryWriter(str(self.run_dir), flush_secs=10)
            if config:
                rows = "\n".join(f"|{key}|{value}|" for key, value in config.items())
                self.tensorboard.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}")
        atexit.register(self.close)

    def _append(self, record: dict[str, Any]) -> None:
        self.lines.write(json.dumps(record, default=str) + "\n")
        self.lines.flush()

    def add_scalar(self, tag: str, value: float, global_step: int) -> None:
        value = float(value)
        self._append(
            {
                "tag": tag,
                "value": value if math.isfinite(value) else None,
                "step": int(global_step),
                "wall_time": time.time(),
            }
        )
        if self.tensorboard is not None:
            self.tensorboard.add_scalar(tag, value, int(global_step))

    def add_scalars(self, prefix: str, values: dict[str, float], global_step: int) -> None:
        """Each ``values[name]`` as the scalar ``<prefix>/<name>``."""
        for name, value in values.items():
            self.add_scalar(f"{prefix}/{name}", value, global_step)

    def close(self) -> None:
        if not self.lines.closed:
            self.lines.close()
        if self.tensorboard is not None:
            self.tensorboard.close()
        atexit.unregister(self.close)


def read_metrics(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Tag -> (steps, values) of the last run in a ``metrics.jsonl`` (or the run directory holding
    it); a value logged as null (not finite) reads as NaN. A half-written last line (a run killed
    mid-write) is skipped; any other unreadable line raises a ValueError naming the file and
    line."""
    path = Path(path)
    path = path / METRICS_FILE if path.is_dir() else path
    if not path.exists():
        raise FileNotFoundError(
            f"{path} not found: the scripts write it under runs/<run_name>/ as they run"
        )
    lines = path.read_text(encoding="utf-8").splitlines()
    scalars: dict[str, list[tuple[int, float]]] = {}
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                break
            raise ValueError(f"{path}:{number}: not a JSON line") from None
        if "run_start" in record:
            scalars = {}
        elif "tag" in record:
            value = record["value"]
            scalars.setdefault(record["tag"], []).append(
                (record["step"], math.nan if value is None else value)
            )
    return {
        tag: (
            np.array([s for s, _ in points], dtype=np.int64),
            np.array([v for _, v in points], dtype=np.float64),
        )
        for tag, points in scalars.items()
    }


def binned_curve(
    episodes: list[dict[str, Any]], value: str, bucket: int
) -> list[dict[str, float | int]]:
    """The mean ``value`` of the episodes (dicts with ``global_step`` and ``value``) that ended in
    each ``bucket`` env frames, as [{"frames_up_to", "episodes", "mean_<value>"}] in order; a bucket
    in which no episode ended is left out."""
    by_bucket: dict[int, list[float]] = {}
    for episode in episodes:
        by_bucket.setdefault((episode["global_step"] - 1) // bucket, []).append(episode[value])
    return [
        {"frames_up_to": (b + 1) * bucket, "episodes": len(v), f"mean_{value}": float(np.mean(v))}
        for b, v in sorted(by_bucket.items())
    ]
