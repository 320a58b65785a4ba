"""Shared fixtures: a tiny real demonstration dataset, written once per test session."""
from __future__ import annotations

from pathlib import Path

import pytest

from mineworld.demos import write_dataset

TINY = {"treechop": 3, "obtain_diamond": 3, "seed": 0, "obf_key": 0, "texture_key": 0}


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data root (MINERL_DATA_ROOT) with 3 Treechop and 3 ObtainDiamond (+ Dense) real demonstrations
    written by ``mineworld.demos`` with ``TINY``'s settings. Read-only: tests that modify data copy it."""
    root = tmp_path_factory.mktemp("tiny_dataset")
    write_dataset(root, workers=2, log=lambda line: None, **TINY)
    return root
