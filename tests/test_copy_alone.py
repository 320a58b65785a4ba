"""Every agent script, copied alone into a directory with no other Python file, runs its documented
command (with tiny sizes): what it needs beyond itself (the world, the data, the shared helpers, a
sibling's checkpoint loader) comes from the installed project (`pip install -e .`), never from files
lying beside it."""

import json
import os
import shutil
import subprocess
import sys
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
    # fine-tunes search_ore's artifacts/search_iron.pt on artifacts/search_iron_rollouts.npz
    # (_write_rollouts)
    "finetune_search": [
        "--init",
        "artifacts/search_iron.pt",
        "--rollouts",
        "artifacts/search_iron_rollouts.npz",
        "--out",
        "artifacts/search_iron_finetuned.pt",
        "--updates",
        "2",
        "--batch-size",
        "4",
        "--threads",
        "1",
        *EVAL,
    ],
}


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MINERL_DATA_ROOT")}
    return {**env, "PYTHONDONTWRITEBYTECODE": "1"}


# Runs each script given as a JSON list of [directory, argv] as `python <script>` would: from its
# own directory, which is also the first entry of sys.path, under the name __main__. One such
# interpreter runs several scripts one after another, so torch's imports (four of a tiny run's
# five seconds) are paid once per interpreter, not once per script. Between scripts it forgets the
# project's modules (those under the project root, argv[2]) and gymnasium's registrations, so a
# script that leans on what an earlier one imported or registered fails as it would alone; the
# imports a script makes resolve through sys.path, where nothing but the installed project holds a
# sibling.
RUNNER = """
import json, os, runpy, sys, traceback
import gymnasium
registered = dict(gymnasium.registry)
root = os.path.realpath(sys.argv[2])
for home, argv in json.loads(sys.argv[1]):
    for name, module in list(sys.modules.items()):
        path = os.path.realpath(getattr(module, "__file__", None) or "/")
        if path.startswith(root + os.sep) and "site-packages" not in path:
            del sys.modules[name]
    gymnasium.registry.clear()
    gymnasium.registry.update(registered)
    os.chdir(home)
    sys.path[0], sys.argv = home, argv
    print(f"== {argv[0]}", flush=True)
    try:
        runpy.run_path(os.path.join(home, argv[0]), run_name="__main__")
    except SystemExit as stop:
        if stop.code not in (None, 0):
            print(f"== {argv[0]} exited with {stop.code}", flush=True)
            sys.exit(1)
    except BaseException:
        traceback.print_exc()
        print(f"== {argv[0]} failed", flush=True)
        sys.exit(1)
"""
# The scripts each interpreter runs, in order: discretize first and alone (every other script reads
# its codebooks), then two interpreters at once (the CI machine's two cores), each ordered so that
# a script's inputs under artifacts/ are written before it starts (digstone, random_search,
# search_ore, finetune_search is the one chain).
WAVES = (
    (("discretize",),),
    (
        ("digstone", "random_search", "search_ore", "finetune_search", "craft_iron", "shield"),
        ("choptree", "flat_bc", "craft_wooden", "scheduler", "craft_stone"),
    ),
)


def _write_rollouts(artifacts: Path) -> None:
    """The shield's and finetune_search's inputs, which run_hierarchy records by playing the whole
    hierarchy: here a few synthetic rows for the codebooks the first wave wrote."""
    import finetune_search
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
    steps = {  # one env's 12 steps of the iron search, the last paid and ending the episode
        "pov": np.zeros((12, 64, 64, 3), np.uint8),
        "action": np.arange(12) % 4,
        "reward": (np.arange(12) == 11) * 64.0,
        "episode": np.zeros(12, np.int64),
        "step": np.arange(12),
        "ended": np.arange(12) == 11,
        "terminated": np.arange(12) == 11,
    }
    finetune_search.save_rollouts(
        artifacts / "search_iron_rollouts.npz", steps, {**meta, "phase": "RandomSearch"}
    )


def _copy_alone(name: str, tiny_dataset: Path, tmp_path: Path) -> list:
    """Copy ``name``.py alone into a directory of its own, whose artifacts/ is the one every script
    shares; return its [directory, argv] for RUNNER."""
    home = tmp_path / name
    home.mkdir()
    (home / "artifacts").symlink_to(tmp_path / "artifacts", target_is_directory=True)
    shutil.copy(ROOT / f"{name}.py", home)
    assert sorted(p.name for p in home.glob("*.py")) == [f"{name}.py"]  # alone
    data = [] if name in WITHOUT_DATA else ["--data-dir", str(tiny_dataset)]
    return [str(home), [f"{name}.py", *data, *SCRIPTS[name]]]


def _start(scripts: list, tmp_path: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", RUNNER, json.dumps(scripts), str(ROOT)],
        cwd=tmp_path,
        env=_clean_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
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
    assert sorted(name for wave in WAVES for names in wave for name in names) == sorted(SCRIPTS)
    (tmp_path / "artifacts").mkdir()
    for wave in WAVES:
        runners = [
            (names, _start([_copy_alone(n, tiny_dataset, tmp_path) for n in names], tmp_path))
            for names in wave
        ]
        finished = []
        for names, runner in runners:  # every runner ends (a hung one killed) before any assert
            try:
                out, _ = runner.communicate(timeout=300)
            except subprocess.TimeoutExpired:
                runner.kill()
                out, _ = runner.communicate()
            finished.append((names, runner, out))
        for names, runner, out in finished:
            assert runner.returncode == 0, (
                f"{names} copied alone, one of them failed:\n{out[-5000:]}"
            )
            assert [line[3:] for line in out.splitlines() if line.startswith("== ")] == [
                f"{n}.py" for n in names
            ]
        if wave == WAVES[0]:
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
        "search_iron_finetuned.pt",
        "shield.pt",
    } <= made
