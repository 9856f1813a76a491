import csv
import io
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
from training.lineage import (
    INIT_HISTORY_DIR,
    LineageError,
    exported_history,
    history_files,
    is_joined,
    join_phase_logs,
    snapshot_history,
    split_phase_logs,
)
from training.loop import TRAIN_LOG, VAL_LOG
from training.network import PatchHeatmapNet, preset
from training.train import model_metadata

from .fake_bop import OBJ_ID, SIZE_MM, write_fake_bop

MODELS = Path(__file__).resolve().parents[2] / "models"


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


def test_phase_logs_join_into_one_log_of_each_kind_and_split_back() -> None:
    logs = {
        1: {TRAIN_LOG: "iteration,loss\r\n2,1.0\r\n4,0.5\n", VAL_LOG: '{"iteration": 4, "x": 1.5e-05}\n'},
        2: {TRAIN_LOG: "iteration,loss,lr\n3,0.3,1e-4\n"},  # a column more, no validation
        3: {VAL_LOG: '{"iteration": 5, "x": NaN}\n\n'},
    }
    joined = join_phase_logs(logs)
    assert joined[TRAIN_LOG] == "phase,iteration,loss,lr\n1,2,1.0,\n1,4,0.5,\n2,3,0.3,1e-4\n"
    assert joined[VAL_LOG] == '{"phase": 1, "iteration": 4, "x": 1.5e-05}\n{"phase": 3, "iteration": 5, "x": NaN}\n'
    assert is_joined(TRAIN_LOG, joined[TRAIN_LOG])
    assert is_joined(VAL_LOG, joined[VAL_LOG])
    assert not is_joined(TRAIN_LOG, logs[1][TRAIN_LOG])
    assert not is_joined(VAL_LOG, logs[1][VAL_LOG])
    assert split_phase_logs(joined) == {
        1: {TRAIN_LOG: "iteration,loss\n2,1.0\n4,0.5\n", VAL_LOG: '{"iteration": 4, "x": 1.5e-05}\n'},
        2: {TRAIN_LOG: "iteration,loss,lr\n3,0.3,1e-4\n"},
        3: {VAL_LOG: '{"iteration": 5, "x": NaN}\n'},
    }
    assert join_phase_logs({}) == {}
    with pytest.raises(LineageError, match="already has"):
        join_phase_logs({1: {TRAIN_LOG: "phase,iteration\n1,2\n"}})
    with pytest.raises(LineageError, match="not a phase number"):
        split_phase_logs({TRAIN_LOG: "phase,iteration\n0,2\n"})
    with pytest.raises(LineageError, match="record 2"):
        split_phase_logs({VAL_LOG: '{"phase": 1}\nnot json\n'})


@pytest.mark.slow
def test_export_writes_one_log_of_each_kind_for_every_training_phase(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    (first.parent / TRAIN_LOG).write_text("iteration,loss\n2,1.0\n4,0.5\n6,0.4\n")
    (first.parent / VAL_LOG).write_text('{"iteration": 4, "x": 1}\n{"iteration": 6, "x": 2}\n')
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=first)
    (second.parent / TRAIN_LOG).write_text("iteration,loss\n3,0.3\n5,0.2\n")  # 5: past the exported checkpoint
    out = tmp_path / "models" / "fakebox"
    out.mkdir(parents=True)
    (out / "phase1_train_log.csv").write_text("iteration,loss\n9,9.0\n")  # a stale old-layout log is replaced
    export(second, out)
    assert (out / TRAIN_LOG).read_text() == "phase,iteration,loss\n1,2,1.0\n1,4,0.5\n2,3,0.3\n"  # cut at 4 and 3
    assert (out / VAL_LOG).read_text() == '{"phase": 1, "iteration": 4, "x": 1}\n'
    assert sorted(f.name for f in out.glob("phase*")) == []
    phases = json.loads((out / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 4), (2, 3)]
    read_phases, logs = exported_history(out)
    assert [(p["phase"], p["iterations"]) for p in read_phases] == [(1, 4), (2, 3)]
    assert logs == {
        1: {TRAIN_LOG: "iteration,loss\n2,1.0\n4,0.5\n", VAL_LOG: '{"iteration": 4, "x": 1}\n'},
        2: {TRAIN_LOG: "iteration,loss\n3,0.3\n"},
    }
    single = tmp_path / "models" / "single"
    export(first, single)  # one phase: the phase column too, and no phases list
    assert (single / TRAIN_LOG).read_text() == "phase,iteration,loss\n1,2,1.0\n1,4,0.5\n"
    assert "phases" not in json.loads((single / CONFIG_FILE).read_text())


@pytest.mark.slow
def test_a_fine_tune_of_an_exported_model_carries_that_model_s_phases(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    (first.parent / TRAIN_LOG).write_text("iteration,loss\n4,0.5\n")
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=first)
    (second.parent / TRAIN_LOG).write_text("iteration,loss\n3,0.3\n")
    (second.parent / VAL_LOG).write_text('{"iteration": 3, "x": 1}\n')
    model = tmp_path / "models" / "fakebox"
    export(second, model)
    third = _checkpoint(tmp_path, "phase3", iteration=5, init=model)
    (third.parent / TRAIN_LOG).write_text("iteration,loss\n5,0.2\n")
    (third.parent / VAL_LOG).write_text('{"iteration": 5, "x": 2}\n')
    export(third, model)  # into the directory it started from: its history is read first
    assert (model / TRAIN_LOG).read_text() == "phase,iteration,loss\n1,4,0.5\n2,3,0.3\n3,5,0.2\n"
    assert (
        model / VAL_LOG
    ).read_text() == '{"phase": 2, "iteration": 3, "x": 1}\n{"phase": 3, "iteration": 5, "x": 2}\n'
    phases, logs = exported_history(model)
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 4), (2, 3), (3, 5)]
    assert phases[2]["train"]["init"] == str(model)
    assert {k: sorted(v) for k, v in logs.items()} == {1: [TRAIN_LOG], 2: [TRAIN_LOG, VAL_LOG], 3: [TRAIN_LOG, VAL_LOG]}
    assert logs[2][VAL_LOG] == '{"iteration": 3, "x": 1}\n'
    assert json.loads((model / CONFIG_FILE).read_text())["phases"] == phases
    single = tmp_path / "models" / "single"
    export(first, single)
    fourth = _checkpoint(tmp_path, "phase4", iteration=2, init=single)
    export(fourth, tmp_path / "models" / "tuned")
    tuned = json.loads((tmp_path / "models" / "tuned" / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in tuned] == [(1, 4), (2, 2)]
    assert (tmp_path / "models" / "tuned" / TRAIN_LOG).read_text() == "phase,iteration,loss\n1,4,0.5\n"
    (single / CONFIG_FILE).unlink()
    with pytest.raises(ExportError, match=r"no config\.json"):
        export(fourth, tmp_path / "models" / "again")


@pytest.mark.slow
def test_a_fine_tune_of_an_old_layout_model_directory_reads_its_phase_files(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=first)
    model = tmp_path / "models" / "fakebox"
    export(second, model)
    for name in (TRAIN_LOG, VAL_LOG):
        (model / name).unlink(missing_ok=True)
    # the layout exported before one log of each kind: phase<k>_* for the earlier phases, the last one's as is
    (model / "phase1_train_log.csv").write_bytes(b"iteration,loss\n2,0.7\r\n4,0.5\r\n")  # resumed elsewhere
    (model / "phase1_val_log.jsonl").write_text('{"iteration": 4, "x": 1}\n')
    (model / TRAIN_LOG).write_text("iteration,loss\n3,0.3\n")
    assert [f.name for f in history_files(model)] == [
        CONFIG_FILE,
        TRAIN_LOG,
        "phase1_train_log.csv",
        "phase1_val_log.jsonl",
    ]
    phases, logs = exported_history(model)
    assert [p["phase"] for p in phases] == [1, 2]
    assert logs == {
        1: {TRAIN_LOG: "iteration,loss\n2,0.7\r\n4,0.5\r\n", VAL_LOG: '{"iteration": 4, "x": 1}\n'},
        2: {TRAIN_LOG: "iteration,loss\n3,0.3\n"},
    }
    third = _checkpoint(tmp_path, "phase3", iteration=5, init=model)
    snapshot_history(model, third.parent)  # what `patchpose train --init models/fakebox` does on start
    (third.parent / TRAIN_LOG).write_text("iteration,loss\n5,0.2\n")
    export(third, model)  # in place: the new layout replaces the old files
    assert (model / TRAIN_LOG).read_text() == "phase,iteration,loss\n1,2,0.7\n1,4,0.5\n2,3,0.3\n3,5,0.2\n"
    assert (model / VAL_LOG).read_text() == '{"phase": 1, "iteration": 4, "x": 1}\n'
    assert list(model.glob("phase*")) == []
    assert [p["phase"] for p in exported_history(model)[0]] == [1, 2, 3]
    (model / CONFIG_FILE).write_text(json.dumps({**json.loads((model / CONFIG_FILE).read_text()), "phases": []}))
    with pytest.raises(LineageError, match="name phase 3"):
        exported_history(model)  # a log of a phase the config does not list


@pytest.mark.slow
def test_a_fine_tune_keeps_the_history_its_init_directory_had_when_it_started(tmp_path: Path) -> None:
    first = _checkpoint(tmp_path, "phase1", iteration=4)
    (first.parent / TRAIN_LOG).write_bytes(b"iteration,loss\n2,0.7\r\n4,0.5\r\n")  # resumed elsewhere: CRLF
    model = tmp_path / "models" / "fakebox"
    export(first, model)
    second = _checkpoint(tmp_path, "phase2", iteration=3, init=model)
    snapshot_history(model, second.parent)  # what `patchpose train --init models/fakebox` does on start
    (second.parent / TRAIN_LOG).write_text("iteration,loss\n3,0.3\n")
    other = _checkpoint(tmp_path, "other", iteration=9)
    (other.parent / TRAIN_LOG).write_text("iteration,loss\n9,0.9\n")
    export(other, model)  # the directory is replaced before the fine-tune is exported
    export(second, tmp_path / "models" / "tuned")
    tuned = tmp_path / "models" / "tuned"
    phases = json.loads((tuned / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 4), (2, 3)]
    assert (tuned / TRAIN_LOG).read_bytes() == b"phase,iteration,loss\n1,2,0.7\n1,4,0.5\n2,3,0.3\n"
    # without the snapshot the directory as it is now is read: the replacement's history
    shutil.rmtree(second.parent / INIT_HISTORY_DIR)
    export(second, tuned)
    phases = json.loads((tuned / CONFIG_FILE).read_text())["phases"]
    assert [(p["phase"], p["iterations"]) for p in phases] == [(1, 9), (2, 3)]
    assert (tuned / TRAIN_LOG).read_text() == "phase,iteration,loss\n1,9,0.9\n2,3,0.3\n"


@pytest.mark.parametrize("name", ["box", "duck", "can"])
def test_a_bundled_model_holds_one_log_of_each_kind_with_every_phase(name: str) -> None:
    model = MODELS / name
    assert list(model.glob("phase*_*")) == []
    assert is_joined(TRAIN_LOG, (model / TRAIN_LOG).read_text())
    phases, logs = exported_history(model)
    assert sorted(logs) == [p["phase"] for p in phases]
    for phase in phases:  # each phase's rows end at the iteration of its checkpoint (the next phase's start)
        rows = list(csv.DictReader(io.StringIO(logs[phase["phase"]][TRAIN_LOG])))
        records = [json.loads(ln) for ln in logs[phase["phase"]][VAL_LOG].splitlines()]
        assert int(rows[-1]["iteration"]) == records[-1]["iteration"] == phase["iterations"]
        assert max(int(r["iteration"]) for r in rows) == phase["iterations"]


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
