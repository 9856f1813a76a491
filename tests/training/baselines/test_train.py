"""``patchpose train-baseline`` end to end on the fake BOP set: checkpoint, logs, validation, resume."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from training.baselines.checkpoint import load_holistic_checkpoint
from training.baselines.train import main
from training.checkpoint import CHECKPOINT_FILE
from training.loop import TRAIN_LOG, VAL_LOG

from ..fake_bop import OBJ_ID


def _args(root: Path, out: Path, kind: str, iterations: int) -> list[str]:
    return [
        "--kind", kind, "--dataset", str(root), "--object", str(OBJ_ID), "--out", str(out), "--name", f"fake_{kind}",
        "--iterations", str(iterations), "--batch-size", "8", "--val-split", "test", "--val-images", "2",
        "--val-every", "2", "--workers", "0", "--threads", "1", "--no-progress",
    ]  # fmt: skip


@pytest.mark.parametrize("kind", ["bb8", "cpm"])
def test_train_baseline_writes_checkpoint_logs_and_resumes(
    fake_bop: Path, tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(_args(fake_bop, out, kind, 3)) == 0
    ckpt = load_holistic_checkpoint(out / CHECKPOINT_FILE)
    assert ckpt.iteration == 3
    assert ckpt.network.kind == kind
    assert ckpt.meta.name == f"fake_{kind}"
    assert ckpt.meta.family == ckpt.network.family
    assert ckpt.meta.region_size_px == ckpt.train["region_size_px"]
    assert ckpt.train["train_frames"] == 4
    rows = list(csv.DictReader((out / TRAIN_LOG).open()))
    assert rows[-1]["iteration"] == "3"
    vals = [json.loads(line) for line in (out / VAL_LOG).read_text().splitlines()]
    assert [v["iteration"] for v in vals] == [2, 3]
    assert vals[-1]["n_images"] == 2
    assert 0.0 <= vals[-1]["proj_2d_5px"] <= 1.0
    # an existing run is never overwritten silently; --resume continues it
    assert main(_args(fake_bop, out, kind, 5)) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main([*_args(fake_bop, out, kind, 5), "--resume"]) == 0
    resumed = load_holistic_checkpoint(out / CHECKPOINT_FILE)
    assert resumed.iteration == 5
    assert any(not np.array_equal(resumed.model[k], ckpt.model[k]) for k in ckpt.model)
    # a different network is refused
    capsys.readouterr()
    assert main([*_args(fake_bop, out, kind, 6), "--resume", "--input-size", "32"]) == 2
    assert "was trained with" in capsys.readouterr().err
