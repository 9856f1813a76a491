"""Before/after pictures of the silhouette refinement: two ``patchpose eval`` runs of the same renders, contours drawn.

For the first ``--frames`` frames (in (scene, image) order, not chosen) of each ``--pair`` ``NAME:OBJ_ID:BEFORE:AFTER``
(the dataset ``DATASET_ROOT/NAME_test``, split ``test``; BEFORE and AFTER eval directories), draws on a crop around the
object the silhouette of BEFORE's pose (red), AFTER's (green) and the truth (blue), labelled with the relative
distance error of each; one row per pair. The figure of ``docs/benchmark.md``::

    python bench/refine_examples.py --pair box:1:runs/rr_eval_box_test:runs/refine3_eval_box_test \\
        --pair duck:2:runs/big3_eval_duck_test:runs/refine3_eval_duck_test --out docs/benchmark/refine_examples.png
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from service.ply import TriangleMesh, read_ply_mesh
from service.silhouette import Window, coverage, projected_vertices
from training.bop import BopDataset, Frame
from training.eval.results_csv import RESULTS_FILE

CROP_PX = 160
ZOOM = 2
COLOURS_RGB = ((255, 60, 60), (60, 255, 60), (80, 160, 255))
"""before, after, truth."""

Pose = tuple[NDArray[np.float64], NDArray[np.float64]]


def read_poses(run: Path) -> dict[tuple[int, int, int], Pose]:
    """``(scene_id, im_id, obj_id) -> (R, t)`` of a run's ``results.csv``."""
    out = {}
    with (run / RESULTS_FILE).open() as fh:
        for r in csv.DictReader(fh):
            R = np.array([float(v) for v in r["R"].split()]).reshape(3, 3)
            t = np.array([float(v) for v in r["t"].split()])
            out[int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"])] = (R, t)
    return out


def draw_contour(image: NDArray[np.uint8], mesh: TriangleMesh, K: NDArray, pose: Pose, rgb: tuple) -> None:
    H, W = image.shape[:2]
    mask = (coverage(mesh, projected_vertices(mesh, K, *pose), Window(0, 0, W, H), 4) > 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(image, contours, -1, rgb, 1)


def tile(dataset: BopDataset, frame: Frame, obj_id: int, mesh: TriangleMesh, before: Pose, after: Pose, label: str):
    gt = next(i for i in frame.instances if i.obj_id == obj_id)
    image = dataset.rgb(frame).copy()
    for pose, rgb in zip((before, after, (gt.R_m2c, gt.t_m2c)), COLOURS_RGB, strict=True):
        draw_contour(image, mesh, frame.K, pose, rgb)
    H, W = image.shape[:2]
    cx, cy = (frame.K @ gt.t_m2c)[:2] / gt.t_m2c[2]
    x0 = int(np.clip(cx - CROP_PX / 2, 0, W - CROP_PX))
    y0 = int(np.clip(cy - CROP_PX / 2, 0, H - CROP_PX))
    crop = image[y0 : y0 + CROP_PX, x0 : x0 + CROP_PX]
    out = cv2.resize(crop, (ZOOM * CROP_PX, ZOOM * CROP_PX), interpolation=cv2.INTER_NEAREST)

    def rel(pose: Pose) -> float:
        return 100.0 * (float(np.linalg.norm(pose[1]) / np.linalg.norm(gt.t_m2c)) - 1.0)

    text = f"{label}: {rel(before):+.1f} % -> {rel(after):+.1f} %"
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pair", action="append", required=True, metavar="NAME:OBJ_ID:BEFORE:AFTER")
    p.add_argument("--datasets", type=Path, default=Path("data"), metavar="DATASET_ROOT")
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(list(argv))
    rows = []
    for pair in args.pair:
        name, obj, before_dir, after_dir = pair.split(":")
        obj_id = int(obj)
        dataset = BopDataset(args.datasets / f"{name}_test", "test")
        mesh = read_ply_mesh(dataset.model_path(obj_id))
        before, after = read_poses(Path(before_dir)), read_poses(Path(after_dir))
        frames = [f for f in dataset.frames() if (f.scene_id, f.im_id, obj_id) in before.keys() & after.keys()]
        if len(frames) < args.frames:
            print(f"refine_examples: {pair}: {len(frames)} frames with a pose in both runs", file=sys.stderr)
            return 2
        tiles = []
        for f in frames[: args.frames]:
            key = (f.scene_id, f.im_id, obj_id)
            tiles.append(tile(dataset, f, obj_id, mesh, before[key], after[key], name))
        rows.append(np.concatenate(tiles, axis=1))
    grid = np.concatenate(rows, axis=0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
