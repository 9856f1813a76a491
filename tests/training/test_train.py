import csv
import io
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from service.model import OnnxModel
from training.checkpoint import CHECKPOINT_FILE, load_checkpoint
from training.export import export
from training.lineage import INIT_HISTORY_DIR, exported_history
from training.train import TRAIN_LOG, VAL_LOG, TrainConfig, lr_at, main, parse_args, prepare_run

from .fake_bop import OBJ_ID, write_fake_bop


def _args(root: Path, out: Path, iterations: int) -> list[str]:
    return [
        "--dataset", str(root), "--object", str(OBJ_ID), "--out", str(out), "--name", "fakebox",
        "--iterations", str(iterations), "--batch-size", "8", "--frames-per-batch", "2",
        "--val-images", "2", "--val-every", "2", "--workers", "0", "--threads", "1", "--no-progress",
    ]  # fmt: skip


def test_lr_schedule_warms_up_then_decays_to_the_floor() -> None:
    cfg = TrainConfig(iterations=1000, lr=1e-3, warmup_iterations=100, min_lr_fraction=0.1)
    assert lr_at(0, cfg) == pytest.approx(1e-5)
    assert lr_at(99, cfg) == pytest.approx(1e-3)
    assert lr_at(550, cfg) == pytest.approx(0.55e-3)
    assert lr_at(1000, cfg) == pytest.approx(1e-4)
    lrs = [lr_at(i, cfg) for i in range(100, 1000)]
    assert all(a >= b for a, b in itertools.pairwise(lrs))


@pytest.mark.slow
def test_train_writes_checkpoint_logs_and_resumes(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=4, n_test=2)
    out = tmp_path / "run"
    assert main(_args(root, out, 3)) == 0
    ckpt = load_checkpoint(out / CHECKPOINT_FILE)
    assert ckpt.iteration == 3
    assert ckpt.meta.name == "fakebox"
    assert ckpt.meta.obj_id == OBJ_ID
    assert ckpt.train["train_frames"] == 4
    rows = list(csv.DictReader((out / TRAIN_LOG).open()))
    assert rows[-1]["iteration"] == "3"
    vals = [json.loads(line) for line in (out / VAL_LOG).read_text().splitlines()]
    assert [v["iteration"] for v in vals] == [2, 3]
    assert 0.0 <= vals[-1]["proj_2d_5px"] <= 1.0
    # an existing run is never overwritten silently; --resume continues it
    assert main(_args(root, out, 5)) == 2
    assert main([*_args(root, out, 5), "--resume"]) == 0
    resumed = load_checkpoint(out / CHECKPOINT_FILE)
    assert resumed.iteration == 5
    log = (out / TRAIN_LOG).read_bytes()  # one line ending before and after the resume (truncation rewrites with \n)
    assert b"\r" not in log
    assert [r["iteration"] for r in csv.DictReader(io.StringIO(log.decode()))] == ["3", "5"]  # each run's last
    assert any(not np.array_equal(resumed.model[k], ckpt.model[k]) for k in ckpt.model)


@pytest.mark.slow
def test_init_starts_a_wider_network_from_a_trained_one(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=4, n_test=2)
    assert main(_args(root, tmp_path / "narrow", 2)) == 0
    base = load_checkpoint(tmp_path / "narrow" / CHECKPOINT_FILE)
    wide_args = [*_args(root, tmp_path / "wide", 0), "--init", str(tmp_path / "narrow" / CHECKPOINT_FILE)]
    assert main([*wide_args, "--fc-sizes", "512", "300"]) == 0
    wide = load_checkpoint(tmp_path / "wide" / CHECKPOINT_FILE)
    assert wide.network.fc_sizes == (512, 300)
    assert wide.train["init"] == str((tmp_path / "narrow" / CHECKPOINT_FILE).resolve())
    np.testing.assert_array_equal(wide.model["fc1.weight"][:256], base.model["fc1.weight"])
    np.testing.assert_array_equal(wide.model["fc3.weight"][:, 256:], 0.0)
    # another architecture (here the output layer) or a narrower one is refused, never silently reinitialised
    assert main([*wide_args, "--output", "softmax", "--out", str(tmp_path / "other")]) == 2
    assert main([*wide_args, "--fc-sizes", "128", "256", "--out", str(tmp_path / "narrower")]) == 2
    # from an exported model directory: the run keeps a copy of that directory's history
    model_dir = tmp_path / "models" / "narrow"
    export(tmp_path / "narrow" / CHECKPOINT_FILE, model_dir)
    assert main([*_args(root, tmp_path / "tuned", 1), "--init", str(model_dir)]) == 0
    snapshot = tmp_path / "tuned" / INIT_HISTORY_DIR
    assert (snapshot / "config.json").read_text() == (model_dir / "config.json").read_text()
    assert (snapshot / TRAIN_LOG).read_text() == (model_dir / TRAIN_LOG).read_text()
    # exported, the fine-tune's one train log holds both phases' rows, oldest first
    export(tmp_path / "tuned" / CHECKPOINT_FILE, tmp_path / "models" / "tuned")
    phases, logs = exported_history(tmp_path / "models" / "tuned")
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 2), (2, 1)]
    tuned = tmp_path / "models" / "tuned"
    rows = list(csv.DictReader((tuned / TRAIN_LOG).open()))
    assert [(r["phase"], r["iteration"]) for r in rows] == [("1", "2"), ("2", "1")]
    records = [json.loads(ln) for ln in (tuned / VAL_LOG).read_text().splitlines()]
    assert [(r["phase"], r["iteration"]) for r in records] == [(1, 2), (2, 1)]
    assert logs[1][TRAIN_LOG] == (tmp_path / "narrow" / TRAIN_LOG).read_text()


@pytest.mark.slow
def test_patch_size_is_configuration_from_training_to_the_exported_model(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=4, n_test=2)
    out = tmp_path / "p16"
    assert main([*_args(root, out, 2), "--patch-size", "16"]) == 0
    ckpt = load_checkpoint(out / CHECKPOINT_FILE)
    assert ckpt.network.patch_size == 16
    model = OnnxModel.load(export(out / CHECKPOINT_FILE, tmp_path / "models" / "p16"))
    assert model.meta.patch_size == 16
    heatmaps = model.predict(np.zeros((3, 3, 16, 16), dtype=np.float32))
    assert heatmaps.shape == (3, 8, model.meta.heatmap_height, model.meta.heatmap_width)
    # a side the encoder cannot pool down evenly is refused before anything is trained
    with pytest.raises(ValueError, match="not divisible"):
        main([*_args(root, tmp_path / "p20", 2), "--patch-size", "20"])


def test_sensor_augmentation_is_off_unless_asked_and_reaches_the_sampling(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=2, n_test=2)
    default, _ = prepare_run(parse_args(_args(root, tmp_path / "a", 1)))
    assert default.sampling.augment.sensor_probability == 0.0
    asked, _ = prepare_run(parse_args([*_args(root, tmp_path / "b", 1), "--sensor-probability", "0.5"]))
    assert asked.sampling.augment.sensor_probability == 0.5
    off, _ = prepare_run(parse_args([*_args(root, tmp_path / "c", 1), "--sensor-probability", "0.5", "--no-augment"]))
    assert off.sampling.augment.sensor_probability == 0.0


def test_step_options_reach_the_run_and_its_checkpoint_and_resume_from_a_plain_run(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=2, n_test=2)
    _, plain_cfg = prepare_run(parse_args(_args(root, tmp_path / "a", 1)))
    assert (plain_cfg.precision, plain_cfg.channels_last, plain_cfg.fused_adam) == ("fp32", False, False)
    out = tmp_path / "run"
    no_val = ["--val-images", "0"]
    assert main([*_args(root, out, 1), *no_val]) == 0
    fast = ["--precision", "bf16", "--channels-last", "--fused-adam"]
    assert main([*_args(root, out, 2), *no_val, *fast, "--resume"]) == 0  # a plain run's optimiser state, fused
    ckpt = load_checkpoint(out / CHECKPOINT_FILE)
    assert ckpt.iteration == 2
    assert {k: ckpt.train[k] for k in ("precision", "channels_last", "fused_adam")} == {
        "precision": "bf16", "channels_last": True, "fused_adam": True,
    }  # fmt: skip
    assert all(v.is_contiguous() and v.dtype == torch.float32 for v in ckpt.model.values())
    with pytest.raises(SystemExit):
        parse_args([*_args(root, out, 1), "--precision", "fp16"])
