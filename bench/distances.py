"""Each bundled model at distances outside its training range, with and without the detection pyramid's levels.

Per object and distance band of :data:`BANDS` (the training renders' 600-1000 mm, about half the calibrated
990 mm, about twice it), ``patchpose synth`` renders ``--num-images`` held-out unoccluded test images at those
distances (the same seed, camera and pool for every band) unless ``DATA/<object>/<band>`` holds them already, and
the service's pipeline (the ``default`` preset, detection in the loop) estimates each pose with each pyramid of
``--pyramids`` (``PipelineConfig.detect_scales``) through :func:`training.eval.run.evaluate_models`, the code of
``patchpose eval``. Printed, one markdown row per object, band and pyramid: the detection rate (a detection within
half a region of the truth), 2D < 5 px, AD{D|I} < 10 % of the diameter, the median relative distance error
``|t_est| / |t_gt| - 1`` and the mean time per image::

    python bench/distances.py --models models --objects box duck can --data data/distances --num-images 30 \\
        --pyramids 1 1,0.5 1,0.5,2
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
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
from training.pipeline_args import scales_arg

ADD_FRACTION = 0.1
SEED = 1000
"""The held-out unoccluded test set's seed (docs/benchmark.md, Data)."""
MAX_MODEL_POINTS = 2000
BANDS = {"trained 600-1000 mm": "600-1000", "near 450-550 mm": "450-550", "far 1800-2000 mm": "1800-2000"}
"""Distance bands: name -> ``patchpose synth --distance``."""


@dataclass(frozen=True)
class Row:
    """One object, band and pyramid: the rates in [0, 1], the median relative distance error, s per image."""

    band: str
    scales: tuple[float, ...]
    n: int
    detected: float
    proj_2d: float
    add_adi: float
    median_distance: float
    time_s: float


def render(mesh: str, distance: str, root: Path, num_images: int, seed: int = SEED) -> Path:
    """The renders of ``mesh`` at ``distance`` (synth's ``MIN-MAX`` mm) under ``root`` (made when absent)."""
    if not (root / "test").is_dir():
        args = ["--mesh", mesh, "--out", str(root), "--split", "test", "--num-images", str(num_images)]
        args += ["--occlusion", "0-0", "--seed", str(seed), "--distance", distance, "--workers", "1", "--quiet"]
        with contextlib.redirect_stdout(sys.stderr):  # stdout is the table's
            status = synth.main(args)
        if status != 0:
            raise RuntimeError(f"patchpose synth failed for {mesh} at {distance} mm")
    return root


def summarise(band: str, scales: tuple[float, ...], results: Sequence[InstanceResult], dataset: BopDataset) -> Row:
    """:class:`Row` of the instances' results on ``dataset`` (an instance without a pose is wrong and has no
    distance error)."""
    truth = {(f.scene_id, f.im_id, i.obj_id): i.t_m2c for f in dataset.frames() for i in reversed(f.instances)}
    detected = np.array([r.detected for r in results])
    proj = np.array([r.proj_2d_px < PROJ_2D_THRESHOLD_PX for r in results])
    add = np.array([r.add_or_adi_mm < ADD_FRACTION * r.diameter_mm for r in results])
    rel = [
        relative_depth_error(r.pose.t_m2c, truth[(r.scene_id, r.im_id, r.obj_id)])
        for r in results
        if r.pose is not None
    ]
    times = [r.time_s for r in results if r.time_s is not None]
    median = float(np.median(rel)) if rel else float("nan")
    return Row(
        band, scales, len(results), float(detected.mean()), float(proj.mean()), float(add.mean()), median,
        float(np.mean(times)),
    )  # fmt: skip


def table(rows_by_object: dict[str, list[Row]]) -> str:
    """The markdown table."""
    lines = [
        "| model | distances | pyramid | images | detected | 2D < 5 px | AD{D\\|I} < 10 % | median distance error "
        "| s / img |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, rows in rows_by_object.items():
        for r in rows:
            pyramid = ", ".join(f"{s:g}" for s in r.scales)
            lines.append(
                f"| {name} | {r.band} | {pyramid} | {r.n} | {r.detected:.2f} | {r.proj_2d:.2f} | {r.add_adi:.2f} "
                f"| {100 * r.median_distance:+.1f} % | {r.time_s:.2f} |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=Path, required=True, help="directory of models/<name>/model.onnx")
    p.add_argument("--objects", nargs="+", required=True, help="model names, also synth's --mesh")
    p.add_argument("--data", type=Path, required=True, help="where the renders are kept, DATA/<object>/<band>")
    p.add_argument("--num-images", type=int, default=30)
    p.add_argument("--seed", type=int, default=SEED, help=f"synth's seed (default {SEED}, the held-out test set's)")
    p.add_argument("--bands", nargs="+", default=list(BANDS), help="distance bands (default: all)")
    p.add_argument(
        "--pyramids", nargs="+", type=scales_arg, default=[(1.0,), (1.0, 0.5)], metavar="S,S,...",
        help="detection pyramids to compare (default: 1 and 1,0.5)",
    )  # fmt: skip
    args = p.parse_args(list(argv))
    unknown = sorted(set(args.bands) - set(BANDS))
    if unknown:
        p.error(f"unknown bands {unknown}; known: {list(BANDS)}")
    rows: dict[str, list[Row]] = {}
    for name in args.objects:
        for band in args.bands:
            root = render(name, BANDS[band], args.data / name / BANDS[band], args.num_images, args.seed)
            dataset = BopDataset(root, "test")
            for scales in args.pyramids:
                pipeline = dataclasses.replace(preset("default"), detect_scales=scales)
                config = EvalConfig(
                    objects=(name,), pipeline=pipeline, vsd=False, progress=False, max_model_points=MAX_MODEL_POINTS
                )
                models = load_models(args.models, [name], config.pipeline)
                evaluation = evaluate_models(dataset, models, config)
                rows.setdefault(name, []).append(summarise(band, scales, evaluation.results, dataset))
                print(table({name: rows[name][-1:]}).splitlines()[-1], file=sys.stderr, flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
