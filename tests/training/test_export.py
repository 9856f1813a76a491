import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from service.metadata import CameraIntrinsics, ModelMetadata
from service.model import OnnxModel
from training.bop import BopDataset
from training.checkpoint import (
    Checkpoint,
    CheckpointError,
    checkpoint_from_export,
    load_checkpoint,
    load_init,
    save_checkpoint,
)
from training.export import CONFIG_FILE, ExportError, export, main, write_samples
from training.lineage import INIT_HISTORY_DIR, snapshot_history
from training.network import PatchHeatmapNet, preset
from training.train import model_metadata

from .fake_bop import OBJ_ID, SIZE_MM, write_fake_bop


def _checkpoint(tmp_path: Path, run: str = "run", iteration: int = 7, init: Path | None = None) -> Path:
    root = write_fake_bop(tmp_path / "bop", n_train=1, n_test=1)
    ds = BopDataset(root, "train")
    net_cfg = preset("cpu")
    torch.manual_seed(0)
    net = PatchHeatmapNet(net_cfg)
    cam = CameraIntrinsics(fx=286.0, fy=286.0, cx=160.0, cy=120.0, width=320, height=240)
    meta = model_metadata("whatever", ds.models_info[OBJ_ID], net_cfg, cam, 96, "obj.ply")
    ckpt = Checkpoint(
        model=net.state_dict(), optimizer=None, iteration=iteration, network=net_cfg,
        train={"distance_range_mm": [550.0, 650.0], "init": None if init is None else str(init)},
        meta=meta, mesh_path=str(ds.model_path(OBJ_ID)),
    )  # fmt: skip
    path = tmp_path / run / "ckpt.pt"
    save_checkpoint(path, ckpt)
    return path


@pytest.mark.slow
def test_export_parity_metadata_and_files(tmp_path: Path) -> None:
    ckpt_path = _checkpoint(tmp_path)
    out = tmp_path / "models" / "fakebox"
    assert main(["--checkpoint", str(ckpt_path), "--out", str(out)]) == 0
    model = OnnxModel.load(out / "model.onnx")
    meta = model.meta
    assert meta.name == "fakebox"
    assert meta.mesh_file == f"obj_{OBJ_ID:06d}.ply"
    assert model.mesh_path is not None
    assert model.mesh_path.is_file()
    assert (meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px, meta.patch_size) == (64, 64, 4, 32)
    np.testing.assert_allclose(np.ptp(meta.corners_3d(), axis=0), SIZE_MM)
    assert meta.heatmap_units == "probability per cell"
    raw = onnx.load(str(out / "model.onnx"))
    assert ModelMetadata.from_props({p.key: p.value for p in raw.metadata_props}) == meta
    config = json.loads((out / CONFIG_FILE).read_text())
    assert config["iterations"] == 7
    assert config["distance_range_mm"] == [550.0, 650.0]

    net = load_checkpoint(ckpt_path).build_network()
    rng = np.random.default_rng(0)
    for n in (1, 13):  # the batch axis is dynamic
        x = rng.standard_normal((n, 3, 32, 32)).astype(np.float32)
        ours = model.predict(x)
        with torch.no_grad():
            ref = net(torch.from_numpy(x)).numpy()
        assert ours.shape == (n, 8, 64, 64)
        assert np.abs(ours - ref).max() / np.abs(ref).max() < 1e-4


def test_export_rejects_a_name_the_metadata_forbids(tmp_path: Path) -> None:
    ckpt_path = _checkpoint(tmp_path)
    with pytest.raises(ExportError, match="cannot name"):
        export(ckpt_path, tmp_path / "bad name!")


def test_samples_copy_images_and_ground_truth(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=1, n_test=3)
    gt_path = write_samples(tmp_path / "model", OBJ_ID, [(root, "test", 2), (root, "train", 1)])
    gt = json.loads(gt_path.read_text())
    assert sorted(gt) == ["bop_test_000000_000000.png", "bop_test_000000_000001.png", "bop_train_000000_000000.png"]
    ds = BopDataset(root, "test")
    frame = ds.frames()[1]
    entry = gt["bop_test_000000_000001.png"]
    np.testing.assert_allclose(entry["R_m2c"], frame.instances[0].R_m2c)
    np.testing.assert_allclose(entry["K"], frame.K)
    assert entry["obj_id"] == OBJ_ID
    assert (gt_path.parent / "bop_test_000000_000001.png").read_bytes() == ds.rgb_path(frame).read_bytes()
    with pytest.raises(ExportError, match="only 3"):
        write_samples(tmp_path / "model", OBJ_ID, [(root, "test", 5)])


@pytest.mark.slow
def test_export_carries_the_logs_of_every_training_phase(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    (first.parent / "train_log.csv").write_text("iteration,loss\n2,1.0\n4,0.5\n6,0.4\n")
    (first.parent / "val_log.jsonl").write_text('{"iteration": 4, "x": 1}\n{"iteration": 6, "x": 2}\n')
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=first)
    (second.parent / "train_log.csv").write_text("iteration,loss\n3,0.3\n")
    out = tmp_path / "models" / "fakebox"
    export(second, out)
    assert (out / "phase1_train_log.csv").read_text() == "iteration,loss\n2,1.0\n4,0.5\n"
    assert (out / "phase1_val_log.jsonl").read_text() == '{"iteration": 4, "x": 1}\n'
    assert (out / "train_log.csv").read_text() == "iteration,loss\n3,0.3\n"
    phases = json.loads((out / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 4), (2, 3)]


@pytest.mark.slow
def test_a_fine_tune_of_an_exported_model_carries_that_model_s_phases(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    (first.parent / "train_log.csv").write_text("iteration,loss\n4,0.5\n")
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=first)
    (second.parent / "train_log.csv").write_text("iteration,loss\n3,0.3\n")
    (second.parent / "val_log.jsonl").write_text('{"iteration": 3, "x": 1}\n')
    model = tmp_path / "models" / "fakebox"
    export(second, model)
    third = _checkpoint(tmp_path, "phase3", iteration=5, init=model)
    (third.parent / "train_log.csv").write_text("iteration,loss\n5,0.2\n")
    export(third, model)  # into the directory it started from: its history is read first
    assert (model / "phase1_train_log.csv").read_text() == "iteration,loss\n4,0.5\n"
    assert (model / "phase2_train_log.csv").read_text() == "iteration,loss\n3,0.3\n"
    assert (model / "phase2_val_log.jsonl").read_text() == '{"iteration": 3, "x": 1}\n'
    assert (model / "train_log.csv").read_text() == "iteration,loss\n5,0.2\n"
    phases = json.loads((model / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 4), (2, 3), (3, 5)]
    assert phases[2]["train"]["init"] == str(model)
    single = tmp_path / "models" / "single"
    export(first, single)
    fourth = _checkpoint(tmp_path, "phase4", iteration=2, init=single)
    export(fourth, tmp_path / "models" / "tuned")
    tuned = json.loads((tmp_path / "models" / "tuned" / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in tuned] == [(1, 4), (2, 2)]
    assert (tmp_path / "models" / "tuned" / "phase1_train_log.csv").read_text() == "iteration,loss\n4,0.5\n"
    (single / CONFIG_FILE).unlink()
    with pytest.raises(ExportError, match=r"no config\.json"):
        export(fourth, tmp_path / "models" / "again")


@pytest.mark.slow
def test_a_fine_tune_keeps_the_history_its_init_directory_had_when_it_started(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    (first.parent / "train_log.csv").write_bytes(b"iteration,loss\n2,0.7\r\n4,0.5\r\n")  # resumed elsewhere: CRLF
    model = tmp_path / "models" / "fakebox"
    export(first, model)
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=model)
    snapshot_history(model, second.parent)  # what `patchpose train --init models/fakebox` does on start
    (second.parent / "train_log.csv").write_text("iteration,loss\n3,0.3\n")
    other = _checkpoint(tmp_path, "other", iteration=9)
    (other.parent / "train_log.csv").write_text("iteration,loss\n9,0.9\n")
    export(other, model)  # the directory is replaced before the fine-tune is exported
    export(second, tmp_path / "models" / "tuned")
    tuned = tmp_path / "models" / "tuned"
    phases = json.loads((tuned / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 4), (2, 3)]
    assert (tuned / "phase1_train_log.csv").read_bytes() == b"iteration,loss\n2,0.7\r\n4,0.5\r\n"  # verbatim
    # without the snapshot the directory as it is now is read: the replacement's history
    shutil.rmtree(second.parent / INIT_HISTORY_DIR)
    export(second, tuned)
    phases = json.loads((tuned / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 9), (2, 3)]


@pytest.mark.slow
def test_an_exported_model_directory_gives_back_the_checkpoint_it_came_from(tmp_path: Path) -> None:
    ckpt_path = _checkpoint(tmp_path)
    out = tmp_path / "models" / "fakebox"
    assert main(["--checkpoint", str(ckpt_path), "--out", str(out)]) == 0
    original = load_checkpoint(ckpt_path)
    back = load_init(out)
    assert load_init(ckpt_path).iteration == back.iteration == original.iteration
    assert back.network == original.network
    assert back.meta == OnnxModel.load(out / "model.onnx").meta
    assert back.optimizer is None
    assert set(back.model) == set(original.model)
    for name, tensor in original.model.items():
        torch.testing.assert_close(back.model[name], tensor, rtol=0, atol=0)
    assert Path(back.mesh_path).is_file()

    (out / "model.onnx").write_bytes(b"not onnx")
    with pytest.raises(CheckpointError, match="not an exported patch model"):
        checkpoint_from_export(out)
