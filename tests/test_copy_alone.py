"""Every agent script, copied alone into a directory with no other Python file, runs its documented
command (with tiny sizes): what it needs beyond itself (the world, the data, the shared helpers, a
sibling's checkpoint loader) comes from the installed project (`pip install -e .`), never from files
lying beside it."""

import os
import shutil
import subprocess
import sys
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path

import numpy as np

from hierarchy.pipeline import WITHOUT_DATA

ROOT = Path(__file__).resolve().parents[1]
TINY_NETWORK = ["--channels", "4", "8", "8", "--hidden", "16", "--threads", "1"]
EVAL = ["--eval-episodes", "1", "--eval-max-steps", "5"]
# Each script's tiny flags; the later ones read what the earlier ones wrote under artifacts/ (their
# defaults).
SCRIPTS = {
    "discretize": ["--kmeans-n-init", "1", "--dp-n-init", "1", "--max-kmeans-samples", "2000"],
    "craft_wooden": ["--epochs", "1", *EVAL],
    "craft_stone": EVAL,
    "scheduler": ["--epochs", "1", "--eval-episodes", "0"],
    "digstone": ["--epochs", "1", *TINY_NETWORK, *EVAL],
    "random_search": EVAL,  # loads artifacts/digstone.pt through the installed digstone module
    "craft_iron": ["--epochs", "1", "--dp-n-init", "1", *EVAL],
    "search_ore": [
        "--epochs",
        "1",
        *TINY_NETWORK,
        *EVAL,
        "--random-search",
        "artifacts/random_search.pt",
    ],
    "choptree": [
        "--total-steps",
        "120",
        "--num-envs",
        "2",
        "--learning-starts",
        "40",
        "--buffer-size",
        "200",
        "--max-episode-steps",
        "30",
        *TINY_NETWORK,
        *EVAL,
    ],
    "flat_bc": ["--max-epochs", "1", *TINY_NETWORK, *EVAL],
    "shield": ["--epochs", "1", *TINY_NETWORK],  # reads artifacts/endings.npz (_write_rollouts)
}


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MINERL_DATA_ROOT")}
    return {**env, "PYTHONDONTWRITEBYTECODE": "1"}


# What each script reads that another wrote under artifacts/, in the order they are started: a
# script starts once those are written, two at a time (the CI machine's cores), the longest chain
# (discretize, digstone, random_search, search_ore) first.
NEEDS = {
    "discretize": (),
    "digstone": ("discretize",),
    "craft_iron": ("discretize",),
    "random_search": ("digstone",),
    "search_ore": ("random_search",),
    "choptree": ("discretize",),
    "flat_bc": ("discretize",),
    "craft_wooden": ("discretize",),
    "scheduler": ("discretize",),
    "shield": ("discretize",),
    "craft_stone": ("discretize",),
}


def _write_rollouts(artifacts: Path) -> None:
    """The shield's input, which run_hierarchy records by playing the whole hierarchy: here a few
    synthetic rows for the codebooks the first wave wrote."""
    import seihai
    import shield

    codebooks = seihai.load_codebooks(artifacts / "codebooks.npz")
    rows = {
        "frames": np.zeros((8, 64, 64), np.uint8),
        "action": np.arange(8) % 4,
        "ended": np.arange(8) % 4 == 3,
        "episode": np.arange(8) // 4,
    }
    meta = {"episodes": 2, "env_frames": 8, "codebook_fingerprint": codebooks.fingerprint}
    shield.save_rollouts(artifacts / "endings.npz", rows, meta)


def _run_alone(name: str, tiny_dataset: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    """Copy ``name``.py alone into a directory of its own, whose artifacts/ is the one every script
    shares, and run it there."""
    home = tmp_path / name
    home.mkdir()
    (home / "artifacts").symlink_to(tmp_path / "artifacts", target_is_directory=True)
    shutil.copy(ROOT / f"{name}.py", home)
    assert sorted(p.name for p in home.glob("*.py")) == [f"{name}.py"]  # alone
    data = [] if name in WITHOUT_DATA else ["--data-dir", str(tiny_dataset)]
    return subprocess.run(
        [sys.executable, f"{name}.py", *data, *SCRIPTS[name]],
        cwd=home,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_every_agent_script_copied_alone_runs(tiny_dataset, tmp_path):
    found = subprocess.run(
        [sys.executable, "-c", "import seihai; print(seihai.__file__)"],
        cwd=tmp_path,
        env=_clean_env(),
        capture_output=True,
        text=True,
    )
    assert found.returncode == 0, (
        "the project is not installed: run `pip install -e .` (see README)"
    )
    assert sorted(NEEDS) == sorted(SCRIPTS)
    (tmp_path / "artifacts").mkdir()
    done: set[str] = set()
    running: dict[Future, str] = {}
    with ThreadPoolExecutor(max_workers=2) as pool:
        while len(done) < len(NEEDS):
            ready = [
                name
                for name, needs in NEEDS.items()
                if name not in done and name not in running.values() and set(needs) <= done
            ]
            for name in ready[: 2 - len(running)]:
                running[pool.submit(_run_alone, name, tiny_dataset, tmp_path)] = name
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                name, run = running.pop(future), future.result()
                assert run.returncode == 0, (
                    f"{name}.py copied alone failed:\n{run.stdout[-2000:]}\n{run.stderr[-3000:]}"
                )
                done.add(name)
                if name == "discretize":
                    _write_rollouts(tmp_path / "artifacts")
    made = {p.name for p in (tmp_path / "artifacts").iterdir()}
    assert {
        "codebooks.npz",
        "craft_wooden.pt",
        "craft_stone.pt",
        "scheduler.pt",
        "digstone.pt",
        "random_search.pt",
        "choptree.pt",
        "flat_bc.pt",
        "craft_iron.pt",
        "search_iron.pt",
        "shield.pt",
    } <= made
