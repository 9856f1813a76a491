"""A tiny, deterministic patch-heatmap network written with ``onnx.helper`` (no torch), for plumbing tests.

The graph maps patches ``(N, 3, P, P)`` float32 to heatmaps ``(N, 8, H, W)`` float32, each map a
softmax over its ``H * W`` cells (sums to 1). Its logits are a fixed template times a gain that
depends on the patch's mean normalised intensity:

    gain = sigmoid(GAIN_SLOPE * mean(patch)),    heatmaps = softmax(gain * template)

The template of corner ``j`` is a log-Gaussian (``sigma_px``) centred on the offset, relative to the
patch centre, of corner ``j`` of the box seen at :data:`FIXTURE_R_m2c`, :data:`FIXTURE_t_m2c` with
the metadata's camera. So bright patches vote sharply for a plausible projected box around
themselves and black patches give flat maps. The weights are fixed, not trained: fine for plumbing
tests, never for accuracy claims.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import onnx
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

from service.geometry import bbox_corners, diameter, look_at_R_m2c, project
from service.metadata import CameraIntrinsics, ModelMetadata
from service.model import MODEL_FILE

OPSET = 17
GAIN_SLOPE = 4.0
BOX_HALF_EXTENTS_MM = (50.0, 35.0, 22.5)
FIXTURE_R_m2c: NDArray[np.float64] = look_at_R_m2c((0.4, -0.6, 0.7))
FIXTURE_t_m2c: NDArray[np.float64] = np.array([0.0, 0.0, 700.0])
LINEMOD_CAMERA = CameraIntrinsics(fx=572.4114, fy=573.57043, cx=325.2611, cy=242.04899, width=640, height=480)
SMALL_CAMERA = CameraIntrinsics(fx=572.4114, fy=573.57043, cx=159.5, cy=119.5, width=320, height=240)
"""LineMOD's focal length on 320 x 240 images (the service tests' frames), the principal point at their centre."""
MESH_FILE = "mesh.ply"


def fixture_metadata(name: str = "fixture", **overrides: Any) -> ModelMetadata:
    """A complete :class:`ModelMetadata` for the fixture network; ``overrides`` replace fields."""
    half = np.asarray(BOX_HALF_EXTENTS_MM)
    corners = bbox_corners(-half, half)
    fields: dict[str, Any] = {
        "name": name,
        "obj_id": 1,
        "architecture": "fixture-template",
        "patch_size": 32,
        "mean": (0.5, 0.5, 0.5),
        "std": (0.25, 0.25, 0.25),
        "heatmap_height": 64,
        "heatmap_width": 64,
        "heatmap_scale_px": 4,
        "sigma_px": 8.0,
        "corners_3d_mm": tuple(tuple(float(v) for v in c) for c in corners),
        "diameter_mm": diameter(corners),
        "camera": LINEMOD_CAMERA,
        "region_size_px": 160,
    }
    fields.update(overrides)
    return ModelMetadata(**fields)


def corner_offsets_px(meta: ModelMetadata) -> NDArray[np.float64]:
    """Offsets ``(8, 2)`` px ``(dx, dy)`` of the box corners from the projected model origin at the fixture pose."""
    K = meta.camera.K()
    uv = project(meta.corners_3d(), K, FIXTURE_R_m2c, FIXTURE_t_m2c)
    origin = project(np.zeros((1, 3)), K, FIXTURE_R_m2c, FIXTURE_t_m2c)
    return uv - origin


def template_logits(meta: ModelMetadata) -> NDArray[np.float32]:
    """Log-Gaussian templates ``(1, 8, H, W)`` around each corner offset, in heatmap cells of the metadata."""
    h, w, s = meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px
    dy = (np.arange(h) - h // 2)[:, None] * float(s)
    dx = (np.arange(w) - w // 2)[None, :] * float(s)
    off = corner_offsets_px(meta)
    d2 = (dx[None] - off[:, 0, None, None]) ** 2 + (dy[None] - off[:, 1, None, None]) ** 2
    return (-d2 / (2.0 * meta.sigma_px**2))[None].astype(np.float32)


def fixture_graph(meta: ModelMetadata) -> onnx.ModelProto:
    """The fixture network for ``meta``'s patch and heatmap sizes, without metadata_props."""
    p, h, w = meta.patch_size, meta.heatmap_height, meta.heatmap_width
    k = meta.num_corners
    inits = [
        numpy_helper.from_array(template_logits(meta), "template"),
        numpy_helper.from_array(np.array(GAIN_SLOPE, dtype=np.float32), "slope"),
        numpy_helper.from_array(np.array([0, k, h * w], dtype=np.int64), "flat_shape"),
        numpy_helper.from_array(np.array([0, k, h, w], dtype=np.int64), "map_shape"),
    ]
    nodes = [
        helper.make_node("ReduceMean", [meta.input_name], ["mean"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Mul", ["mean", "slope"], ["pre_gain"]),
        helper.make_node("Sigmoid", ["pre_gain"], ["gain"]),
        helper.make_node("Mul", ["gain", "template"], ["logits"]),
        helper.make_node("Reshape", ["logits", "flat_shape"], ["flat_logits"]),
        helper.make_node("Softmax", ["flat_logits"], ["flat_maps"], axis=-1),
        helper.make_node("Reshape", ["flat_maps", "map_shape"], [meta.output_name]),
    ]
    graph = helper.make_graph(
        nodes,
        "patchpose_fixture",
        [helper.make_tensor_value_info(meta.input_name, TensorProto.FLOAT, ["N", 3, p, p])],
        [helper.make_tensor_value_info(meta.output_name, TensorProto.FLOAT, ["N", k, h, w])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def write_model(path: Path, model: onnx.ModelProto, props: dict[str, str]) -> Path:
    """Write ``model`` to ``path`` with ``props`` as its ``metadata_props`` (replacing any)."""
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


BOX_FACES: tuple[tuple[int, int, int], ...] = (
    (0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
    (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3),
)  # fmt: skip
"""The 12 triangles of a box whose 8 vertices are in ``service.geometry.bbox_corners`` order."""


def write_box_ply(path: Path, meta: ModelMetadata) -> Path:
    """An ASCII PLY (mm) of the metadata's box: 8 vertices, 12 triangles."""
    faces = BOX_FACES
    lines = ["ply", "format ascii 1.0", "element vertex 8", "property float x", "property float y"]
    lines += ["property float z", f"element face {len(faces)}", "property list uchar int vertex_indices"]
    lines += ["end_header"]
    lines += [" ".join(f"{v:.4f}" for v in c) for c in meta.corners_3d()]
    lines += [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def build_fixture_model(out_dir: Path, name: str = "fixture", **meta_overrides: Any) -> Path:
    """Write ``out_dir/<name>/model.onnx`` (and the mesh when ``mesh_file`` is set); returns the ONNX path.

    ``meta_overrides`` replace :class:`ModelMetadata` fields; the graph follows the resulting patch and
    heatmap sizes, so the file always matches its own metadata.
    """
    meta = fixture_metadata(name, **meta_overrides)
    path = write_model(Path(out_dir) / name / MODEL_FILE, fixture_graph(meta), meta.to_props())
    if meta.mesh_file:
        write_box_ply(path.parent / meta.mesh_file, meta)
    return path
