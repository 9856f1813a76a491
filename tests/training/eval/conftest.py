"""Fixtures of the ``training.eval`` tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.training.eval.tiny_bop import write_tiny_bop
from training.bop import BopDataset


@pytest.fixture
def dataset(tmp_path: Path) -> BopDataset:
    return write_tiny_bop(tmp_path / "bop")
