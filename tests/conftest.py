"""Shared fixtures, made once per test session: a tiny real demonstration dataset and its
codebooks."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

# The suite runs in one process per core (`pytest -n logical`), each with torch's threads: while one
# waits, its OpenMP threads sleep instead of spinning on the cores the other process needs. It is
# read once, when torch loads its OpenMP runtime, so it is set before torch is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402
from filelock import FileLock  # noqa: E402

from mineworld.demos import ALL_DATASETS, write_dataset

TINY = {"treechop": 3, "obtain_diamond": 3, "seed": 0, "obf_key": 0, "texture_key": 0}
# Every dataset name, with enough Treechop demonstrations for minerl's k-means tutorial's
# batch_iter(16, 32, 2).
EVERY = {
    "treechop": 16,
    "obtain_diamond": 2,
    "seed": 1,
    "obf_key": 2,
    "texture_key": 1,
    "datasets": ALL_DATASETS,
}


def made_once(factory: pytest.TempPathFactory, name: str, make: Callable[[Path], None]) -> Path:
    """The directory ``name`` filled by ``make``, once per test run: under ``pytest -n`` the first
    process to ask makes it beside each process's own directory, named for the run, and the others
    wait for it. It is made under another name and renamed, so no process reads half of it."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        root = factory.mktemp(name, numbered=False)
        make(root)
        return root
    # the run's id: a directory of an earlier run (an older dataset) is never taken for this one's
    root = factory.getbasetemp().parent / f"{name}-{os.environ['PYTEST_XDIST_TESTRUNUID']}"
    with FileLock(f"{root}.lock"):
        if not root.exists():
            partial = root.with_name(f"{root.name}.partial")
            shutil.rmtree(partial, ignore_errors=True)
            partial.mkdir()
            make(partial)
            partial.rename(root)
    return root


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data root (MINERL_DATA_ROOT) with 3 Treechop and 3 ObtainDiamond (+ Dense) real
    demonstrations written by ``mineworld.demos`` with ``TINY``'s settings. Read-only: tests that
    modify data copy it."""
    return made_once(
        tmp_path_factory,
        "tiny_dataset",
        lambda root: write_dataset(root, workers=2, log=lambda line: None, **TINY),
    )


@pytest.fixture(scope="session")
def every_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data root with all of mineworld's MineRL datasets (raw, VectorObf, ObtainIronPickaxe)
    written by ``mineworld.demos`` with ``EVERY``'s settings. Read-only."""
    return made_once(
        tmp_path_factory,
        "every_dataset",
        lambda root: write_dataset(root, workers=2, log=lambda line: None, **EVERY),
    )


@pytest.fixture(scope="session")
def tiny_codebooks(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """codebooks.npz of ``tiny_dataset`` (discretize.py with small K-means settings). Read-only:
    tests copy it into their working directory with ``codebooks_in``."""
    import discretize

    def make(out: Path) -> None:
        with pytest.MonkeyPatch.context() as mp:
            mp.chdir(out)  # discretize writes runs/ under the working directory
            discretize.train(
                discretize.parse_args(
                    [
                        "--data-dir",
                        str(tiny_dataset),
                        "--out",
                        "codebooks.npz",
                        "--kmeans-n-init",
                        "1",
                        "--dp-n-init",
                        "1",
                        "--max-kmeans-samples",
                        "2000",
                    ]
                )
            )

    return made_once(tmp_path_factory, "tiny_codebooks", make) / "codebooks.npz"


def codebooks_in(directory: Path, tiny_codebooks: Path) -> Path:
    """Copy the session's codebooks to ``directory``/codebooks.npz, where the scripts under test
    look."""
    shutil.copy(tiny_codebooks, directory / "codebooks.npz")
    return directory


def assert_first_member_is_the_single_classifier(
    single: torch.nn.Module, ensemble: torch.nn.Module, k: int
) -> None:
    """``ensemble`` (an --ensemble K network) holds ``k`` members: the first is ``single`` (the
    --ensemble 1 network of the same seed) weight for weight, and the second starts elsewhere, so
    it is another classifier."""
    members = ensemble.members
    assert len(members) == k
    for name, weight in single.state_dict().items():
        assert torch.equal(weight, members[0].state_dict()[name])
    assert not torch.equal(members[0].net[0].weight, members[1].net[0].weight)
