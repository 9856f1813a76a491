"""Each bundled model through other cameras: renders made with each camera, the service's pipeline on them.

Per object and camera of :data:`CAMERAS` (the training camera, focal length x0.5, x1.5 and x2, 1280 x 720 and
1920 x 1080 frames, the principal point 60 px off the centre), ``patchpose synth`` renders ``--num-images`` held-out
unoccluded test images with that camera (``--fx --fy --cx --cy --width --height``; the same seed, distances and
pool for every camera) unless ``DATA/<object>/<camera>`` holds them already, and the service's pipeline (the
``default`` preset, detection in the loop, the frame's ``K``) estimates each pose through
:func:`training.eval.run.evaluate_models`, the code of ``patchpose eval``. Printed, one markdown row per object and
camera: 2D < 5 px with the threshold scaled to the native focal length (``5 fx / fx_native``: the same angle),
AD{D|I} < 10 % of the diameter, the median relative distance error ``|t_est| / |t_gt| - 1`` and the mean time per
image, and each rate's difference from the native camera's (points)::

    python bench/cameras.py --models models --objects box duck can --data data/cameras --num-images 100
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.pipeline.config import preset
from training import synth
from training.bop import BopDataset
from training.eval.config import EvalConfig
from training.eval.estimators import load_models
from training.eval.run import evaluate_models
from training.eval.scoring import InstanceResult
from training.metrics import PROJ_2D_THRESHOLD_PX, relative_depth_error

FX, FY, CX, CY = 572.4114, 573.57043, 325.2611, 242.04899
"""The bundled models' training camera (LineMOD's), 640 x 480."""
ADD_FRACTION = 0.1
SEED = 1000
"""The held-out unoccluded test set's seed (docs/benchmark.md, Data)."""
MAX_MODEL_POINTS = 2000


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: focal lengths and principal point px, frame size px."""

    name: str
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def synth_args(self) -> list[str]:
        values = (self.fx, self.fy, self.cx, self.cy)
        args = [f"--{k}={v:.4f}" for k, v in zip(("fx", "fy", "cx", "cy"), values, strict=True)]
        return [*args, f"--width={self.width}", f"--height={self.height}"]


CAMERAS = (
    Camera("native", FX, FY, CX, CY, 640, 480),
    Camera("focal x0.5", 0.5 * FX, 0.5 * FY, CX, CY, 640, 480),
    Camera("focal x1.5", 1.5 * FX, 1.5 * FY, CX, CY, 640, 480),
    Camera("focal x2", 2 * FX, 2 * FY, CX, CY, 640, 480),
    Camera("1280x720", 1.5 * FX, 1.5 * FY, 639.5, 359.5, 1280, 720),
    Camera("1920x1080", 2.25 * FX, 2.25 * FY, 959.5, 539.5, 1920, 1080),
    Camera("principal point +60 px", FX, FY, 319.5 + 60, 239.5 + 60, 640, 480),
)


@dataclass(frozen=True)
class Row:
    """One object through one camera: the rates in [0, 1], the median relative distance error, s per image."""

    camera: Camera
    n: int
    proj_2d: float
    add_adi: float
    median_distance: float
    time_s: float


def render(mesh: str, camera: Camera, root: Path, num_images: int) -> Path:
    """The renders of ``mesh`` through ``camera`` under ``root`` (made by ``patchpose synth`` when absent)."""
    if not (root / "test").is_dir():
        args = ["--mesh", mesh, "--out", str(root), "--split", "test", "--num-images", str(num_images)]
        args += ["--occlusion", "0-0", "--seed", str(SEED), "--workers", "1", "--quiet", *camera.synth_args()]
        with contextlib.redirect_stdout(sys.stderr):  # stdout is the table's
            status = synth.main(args)
        if status != 0:
            raise RuntimeError(f"patchpose synth failed for {mesh} through {camera.name}")
    return root


def summarise(camera: Camera, results: Sequence[InstanceResult], dataset: BopDataset) -> Row:
    """:class:`Row` of the instances' results on ``dataset`` (an instance without a pose is wrong and has no
    distance error)."""
    truth = {(f.scene_id, f.im_id, i.obj_id): i.t_m2c for f in dataset.frames() for i in reversed(f.instances)}
    threshold = PROJ_2D_THRESHOLD_PX * camera.fx / FX
    proj = np.array([r.proj_2d_px < threshold for r in results])
    add = np.array([r.add_or_adi_mm < ADD_FRACTION * r.diameter_mm for r in results])
    rel = [
        relative_depth_error(r.pose.t_m2c, truth[(r.scene_id, r.im_id, r.obj_id)])
        for r in results
        if r.pose is not None
    ]
    times = [r.time_s for r in results if r.time_s is not None]
    median = float(np.median(rel)) if rel else float("nan")
    return Row(camera, len(results), float(proj.mean()), float(add.mean()), median, float(np.mean(times)))


def table(rows_by_object: dict[str, list[Row]]) -> str:
    """The markdown table, native-camera differences in points."""
    lines = [
        "| model | camera | images | 2D < 5 px (scaled) | Δ | AD{D\\|I} < 10 % | Δ | median distance error | s / img |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, rows in rows_by_object.items():
        native = rows[0]
        for r in rows:
            d2 = 100 * (r.proj_2d - native.proj_2d)
            d3 = 100 * (r.add_adi - native.add_adi)
            lines.append(
                f"| {name} | {r.camera.name} | {r.n} | {r.proj_2d:.2f} | {d2:+.0f} | {r.add_adi:.2f} | {d3:+.0f} "
                f"| {100 * r.median_distance:+.1f} % | {r.time_s:.2f} |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=Path, required=True, help="directory of models/<name>/model.onnx")
    p.add_argument("--objects", nargs="+", required=True, help="model names, also synth's --mesh")
    p.add_argument("--data", type=Path, required=True, help="where the renders are kept, DATA/<object>/<camera>")
    p.add_argument("--num-images", type=int, default=100)
    p.add_argument("--cameras", nargs="+", default=[c.name for c in CAMERAS], help="camera names (default: all)")
    args = p.parse_args(list(argv))
    cameras = [c for c in CAMERAS if c.name in args.cameras]
    if not cameras or cameras[0].name != "native":
        p.error("the native camera is the reference: name it first (or name no camera)")
    rows: dict[str, list[Row]] = {}
    for name in args.objects:
        config = EvalConfig(
            objects=(name,), pipeline=preset("default"), vsd=False, progress=False, max_model_points=MAX_MODEL_POINTS
        )
        models = load_models(args.models, [name], config.pipeline)
        for camera in cameras:
            root = render(name, camera, args.data / name / camera.name.replace(" ", "_"), args.num_images)
            dataset = BopDataset(root, "test")
            evaluation = evaluate_models(dataset, models, config)
            rows.setdefault(name, []).append(summarise(camera, evaluation.results, dataset))
            print(table({name: rows[name][-1:]}).splitlines()[-1], file=sys.stderr, flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
