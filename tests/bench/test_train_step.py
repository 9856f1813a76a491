"""``bench/train_step.py``: the sampling breakdown times the real ``sample_batch``, the loop rate skips the start."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import training.patches as patches_module
from tests.bench.scripts import load_script
from training.loop import TRAIN_LOG
from training.network import preset
from training.patches import FrameCrop, FramePool, SamplingConfig


def test_nested_timed_calls_count_once_in_the_outermost_part() -> None:
    bench = load_script("train_step")
    timer = bench.PartTimer()
    inner = timer.wrap("inner", time.sleep)

    def both() -> None:
        inner(0.01)
        time.sleep(0.01)

    outer = timer.wrap("outer", both)
    outer()
    inner(0.01)
    assert set(timer.seconds) == {"outer", "inner"}
    assert timer.seconds["outer"] >= 0.02
    assert 0.01 <= timer.seconds["inner"] < timer.seconds["outer"]


def test_sampling_parts_are_the_functions_sample_batch_calls_and_are_restored() -> None:
    bench = load_script("train_step")
    rng = np.random.default_rng(0)
    mask = np.zeros((120, 120), bool)
    mask[40:80, 40:80] = True
    crop = FrameCrop(rng.integers(0, 255, (120, 120, 3), dtype=np.uint8), mask, rng.uniform(30, 90, (8, 2)),
                     np.array([8, 8, 112, 112]))  # fmt: skip
    photo = rng.integers(0, 255, (100, 100, 3), dtype=np.uint8)
    inputs = SimpleNamespace(
        pool=FramePool([crop]), backgrounds=[photo], net_config=preset("cpu", fc_sizes=(32, 32)),
        sampling=SamplingConfig(batch_size=10, frames_per_batch=1),
    )  # fmt: skip
    originals = {name: getattr(patches_module, name) for name in bench.SAMPLING_PARTS}
    ms = bench.measure_sampling(inputs, 2)
    assert set(ms) == {"total", *bench.SAMPLING_PARTS.values()}
    assert sum(v for k, v in ms.items() if k != "total") <= ms["total"]
    assert all(getattr(patches_module, name) is fn for name, fn in originals.items())


def test_loop_rate_leaves_out_the_first_window(tmp_path: Path) -> None:
    bench = load_script("train_step")
    (tmp_path / TRAIN_LOG).write_text(
        "iteration,loss,lr,patches_per_s,elapsed_s\n10,1,0.1,20.0,5\n20,1,0.1,100.0,6\n30,1,0.1,140.0,7\n"
    )
    assert bench.loop_rate(tmp_path) == pytest.approx(120.0)
    (tmp_path / TRAIN_LOG).write_text("iteration,loss,lr,patches_per_s,elapsed_s\n10,1,0.1,20.0,5\n")
    with pytest.raises(ValueError, match="loop-iterations"):
        bench.loop_rate(tmp_path)
