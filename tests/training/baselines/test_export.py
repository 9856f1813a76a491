"""``patchpose export-baseline``: torch <-> onnxruntime parity, self-describing metadata, files, typed errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from service.metadata import CameraIntrinsics, ModelMetadata
from service.model import OnnxModel
from training.baselines.checkpoint import (
    HolisticCheckpoint,
    build_network,
    load_holistic_checkpoint,
    save_holistic_checkpoint,
)
from training.baselines.config import HolisticConfig, preset
from training.baselines.export import export_baseline, main
from training.baselines.train import baseline_metadata
from training.bop import BopDataset
from training.checkpoint import CheckpointError, load_checkpoint
from training.export import CONFIG_FILE, ExportError
from training.export import main as export_patch_main

from ..fake_bop import OBJ_ID, write_fake_bop
from ..test_export import _checkpoint as patch_checkpoint

CAMERA = CameraIntrinsics(fx=286.0, fy=286.0, cx=160.0, cy=120.0, width=320, height=240)


def baseline_checkpoint(tmp_path: Path, kind: str) -> Path:
    """A randomly initialised baseline (every layer random, the zero-initialised BB8 output too) of the fake box."""
    root = write_fake_bop(tmp_path / "bop", n_train=1, n_test=1)
    ds = BopDataset(root, "train")
    cfg = preset(kind)
    torch.manual_seed(0)
    net = build_network(cfg)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.1)
    meta = baseline_metadata("whatever", ds.models_info[OBJ_ID], cfg, CAMERA, 96, "obj.ply")
    ckpt = HolisticCheckpoint(
        model=net.state_dict(), optimizer=None, iteration=7, network=cfg,
        train={"distance_range_mm": [550.0, 650.0]}, meta=meta, mesh_path=str(ds.model_path(OBJ_ID)),
    )  # fmt: skip
    path = tmp_path / "run" / "ckpt.pt"
    save_holistic_checkpoint(path, ckpt)
    return path


@pytest.mark.parametrize(
    ("kind", "family", "shape"), [("bb8", "holistic-corners", (16,)), ("cpm", "holistic-heatmap", (8, 16, 16))]
)
def test_export_parity_metadata_and_files(tmp_path: Path, kind: str, family: str, shape: tuple[int, ...]) -> None:
    ckpt_path = baseline_checkpoint(tmp_path, kind)
    out = tmp_path / "models_baselines" / f"fakebox_{kind}"
    assert main(["--checkpoint", str(ckpt_path), "--out", str(out)]) == 0
    model = OnnxModel.load(out / "model.onnx")  # the service's loader accepts the holistic output shapes
    meta = model.meta
    assert (meta.name, meta.family, meta.input_size, meta.patch_size) == (f"fakebox_{kind}", family, 64, 64)
    assert meta.output_shape == shape
    assert meta.architecture == f"patchpose-holistic/{kind}"
    assert meta.region_size_px == 96
    assert model.mesh_path is not None
    assert model.mesh_path.is_file()
    raw = onnx.load(str(out / "model.onnx"))
    assert ModelMetadata.from_props({p.key: p.value for p in raw.metadata_props}) == meta
    config = json.loads((out / CONFIG_FILE).read_text())
    assert config["iterations"] == 7
    assert HolisticConfig.from_dict(config["network"]) == preset(kind)

    net = load_holistic_checkpoint(ckpt_path).build_network()
    rng = np.random.default_rng(0)
    for n in (1, 5):  # the batch axis is dynamic
        x = rng.standard_normal((n, 3, 64, 64)).astype(np.float32)
        ours = model.predict(x)
        with torch.no_grad():
            ref = net(torch.from_numpy(x)).numpy()
        assert ours.shape == (n, *shape)
        assert np.abs(ref).max() > 0
        assert np.abs(ours - ref).max() / np.abs(ref).max() < 1e-4
    assert model.predict(np.zeros((0, 3, 64, 64), np.float32)).shape == (0, *shape)


def test_checkpoint_kinds_are_never_mixed(tmp_path: Path) -> None:
    baseline = baseline_checkpoint(tmp_path / "b", "bb8")
    patch = patch_checkpoint(tmp_path / "p")
    with pytest.raises(CheckpointError, match="holistic-corners baseline checkpoint"):
        load_checkpoint(baseline)
    assert export_patch_main(["--checkpoint", str(baseline), "--out", str(tmp_path / "m" / "x")]) == 2
    with pytest.raises(CheckpointError, match="not a holistic baseline"):
        load_holistic_checkpoint(patch)
    with pytest.raises(ExportError, match="not a holistic baseline"):
        export_baseline(patch, tmp_path / "m" / "y")
    with pytest.raises(ExportError, match="cannot name"):
        export_baseline(baseline, tmp_path / "bad name!")
