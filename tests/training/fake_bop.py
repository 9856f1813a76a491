"""A tiny BOP dataset for the training tests: a box drawn as its filled silhouette, no renderer needed."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh

from service.geometry import K_from_intrinsics, look_at_R_m2c, project
from training.bop import BopWriter, Frame, FrameAnnotation, ObjectInfo, instance_from_masks

OBJ_ID = 7
SIZE_MM = np.array([80.0, 60.0, 40.0])
K = K_from_intrinsics(286.0, 286.0, 160.0, 120.0)
WH = (320, 240)


def _frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    d = rng.normal(size=3)
    d[2] = abs(d[2]) + 0.3
    R = look_at_R_m2c(d / np.linalg.norm(d))
    t = np.array([rng.uniform(-20, 20), rng.uniform(-15, 15), rng.uniform(550, 650)])
    verts = trimesh.creation.box(extents=SIZE_MM).vertices
    uv = project(verts, K, R, t)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    mask = np.zeros((WH[1], WH[0]), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    rgb = rng.integers(0, 255, (WH[1], WH[0], 3), dtype=np.uint8)
    ys, xs = np.mgrid[0 : WH[1], 0 : WH[0]]
    tex = np.stack([(xs * 3) % 255, (ys * 5) % 255, np.full_like(xs, 200)], axis=2).astype(np.uint8)
    rgb[mask > 0] = tex[mask > 0]
    return rgb, mask > 0, R, t


def write_fake_bop(root: Path, n_train: int = 6, n_test: int = 3, seed: int = 0) -> Path:
    """Write ``root/models`` (box PLY + models_info) and the ``train`` / ``test`` splits; returns ``root``."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.box(extents=SIZE_MM)
    (root / "models").mkdir(parents=True, exist_ok=True)
    mesh.export(root / "models" / f"obj_{OBJ_ID:06d}.ply")
    info = ObjectInfo(
        obj_id=OBJ_ID,
        diameter_mm=float(np.linalg.norm(SIZE_MM)),
        min_xyz=-SIZE_MM / 2,
        size_xyz=SIZE_MM,
    )
    for split, n in (("train", n_train), ("test", n_test)):
        writer = BopWriter(root, split)
        writer.write_models_info({OBJ_ID: info})
        anns = []
        for im_id in range(n):
            rgb, mask, R, t = _frame(rng)
            inst, n_all, n_vis = instance_from_masks(OBJ_ID, R, t, mask, mask)
            writer.write_images(0, im_id, rgb, [mask], [mask])
            anns.append(FrameAnnotation(Frame(0, im_id, K, (inst,)), (n_all,), (n_vis,)))
        writer.write_scene(0, anns)
    return root
