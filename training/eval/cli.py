"""``patchpose eval``: run the service's pipeline on a BOP split and score it.

The pipeline is a preset of :mod:`service.pipeline.config` (``--preset default``, what the service runs, or
``paper``) with the overrides of :mod:`training.pipeline_args`; the research rules of :mod:`training.research`
replace the service's where asked (``--aggregation``, ``--pose-rule``, ``--sampling``).

For every model ``models/<name>/model.onnx`` a :class:`service.pipeline.estimator.PoseEstimator` is built on
:meth:`service.model.OnnxModel.predict`, exactly as the service does (:mod:`training.eval.estimators`), and run
on every frame of the split that shows the model's object (``meta.obj_id``), with the frame's ``K`` and
detection in the loop (or, for ablations, the ground-truth region; :mod:`training.eval.run`). Errors come from
:mod:`training.metrics` and :mod:`training.bop19` with every vertex of the dataset's ``models/obj_XXXXXX.ply``
(not the ONNX metadata; ``--max-model-points N`` samples N of them) and the dataset's diameter; the 3D metric is
ADI for a model whose metadata ``symmetry`` is not ``"none"``, ADD otherwise (:mod:`training.eval.scoring`). The
BOP 2019 errors (MSSD, MSPD, VSD) use the symmetries of the dataset's ``models_info``; VSD renders the model's
depth at both poses (headless EGL) and needs the split's depth images (``patchpose synth --depth``): without them
VSD and AR are null, and ``--no-vsd`` skips it.

``--sensor NAME[,NAME...]|all`` passes every test image through those camera effects of :mod:`training.sensor`
(white balance, exposure, gamma, vignetting, sensor noise, blur, JPEG) before the estimator sees it, with
parameters drawn per frame from :class:`training.sensor.SensorConfig` seeded by ``(--sensor-seed, scene_id,
im_id)`` (:func:`training.eval.run.sensor_image`): the same image gets the same draw whichever frames are
evaluated. The ground truth and the scoring do not change; ``metrics.json`` records the effects under ``config``.

Unit of evaluation: one ground-truth instance. With detection in the loop the estimator is asked for as
many poses as the frame has instances of the object (one in LineMOD, LM-O, YCB-V) and the poses are
matched to instances greedily, best score first, each to the free instance with the smallest AD{D|I}
error; an instance left without a pose is a failure (infinite error) at every threshold.

Outputs in ``OUT_DIR``:

* ``results.csv``: BOP results format as the BOP toolkit reads it, one row per returned pose,
  ``scene_id,im_id,obj_id,score,R,t,time`` with ``R`` as 9 space-separated row-major values, ``t`` as 3
  space-separated values in mm and ``time`` the image's run time in seconds, the sum of every estimator call on
  the image (all objects), the same on each of its rows (:mod:`training.eval.results_csv`). For the toolkit's
  scripts name it ``METHOD_DATASET-SPLIT.csv``.
* ``metrics.json``: per object and overall (pooled over instances), the summary of
  :func:`training.eval.stats.summarise` (the paper's rates, AUC ADD(-S) and AUC ADD-S, BOP 2019's AR, AR_VSD,
  AR_MSSD, AR_MSPD) and the same broken down by occlusion (``1 - visib_fract``) bins
  :data:`training.eval.stats.OCCLUSION_BINS`. Rates are fractions in [0, 1]; mean / median errors are over the
  instances that received a pose. Under ``calibration`` (per object and overall; ``None`` without any pose) how
  well the pose score predicts correctness (:func:`training.eval.calibration.calibration`). Under
  ``environment`` the machine it ran on (:func:`training.environment.describe`: library versions, CPU,
  instruction sets): the poses are deterministic on one machine, not across machines.
* ``curves.json``: accuracy-threshold curves (2D 0-50 px, AD{D|I} 0-0.5 x diameter, ADD-S and ADD(-S) 0-100 mm)
  and the BOP 2019 recalls at each of their thresholds, per object and overall, and under ``by_occlusion`` the
  same per occlusion bin (``None`` for an empty bin); ``--plots`` draws them (:mod:`training.plots`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from training.eval.config import SAMPLINGS, EvalConfig
from training.eval.errors import EvaluationError
from training.eval.report import PLOT_FILES
from training.eval.run import evaluate_split
from training.pipeline_args import add_pipeline_arguments, pipeline_from_args
from training.research.aggregation import AGGREGATIONS
from training.research.rules import POSE_RULES, ResearchRules
from training.sensor import EFFECTS, UnknownEffectError, parse_effects


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose eval", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True, help="BOP dataset root")
    p.add_argument("--split", default="test", help="split directory of the dataset (default: test)")
    p.add_argument("--models", type=Path, required=True, help="directory of models/<name>/model.onnx")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--objects", nargs="+", default=[], metavar="NAME", help="model names (comma or space separated)")
    p.add_argument("--num-patches", type=int, default=64, help="patches sampled per region (default: 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--limit", type=int, default=None, help="at most N frames per object")
    p.add_argument("--gt-region", action="store_true", help="skip detection: use the ground-truth region")
    p.add_argument(
        "--max-model-points", type=int, default=None, metavar="N",
        help="sample N of the model's vertices (seed 0) for the point-based errors (default: every vertex, "
        "as the BOP toolkit)",
    )  # fmt: skip
    p.add_argument("--no-vsd", action="store_true", help="skip BOP 2019's VSD (its depth renders): VSD and AR null")
    p.add_argument(
        "--aggregation",
        default="mean",
        choices=sorted(AGGREGATIONS),
        help="heatmap aggregation rule (default: the service's, mean; the others: training.research.aggregation); "
        "the rescaled pass and the weighted corners need a calibration for it (patchpose calibrate --aggregation)",
    )
    p.add_argument(
        "--pose-rule",
        default="global",
        choices=POSE_RULES,
        help="pose from each corner's global maximum (default), or from its local maxima (training.research)",
    )
    p.add_argument(
        "--sampling",
        default="uniform",
        choices=(*SAMPLINGS, "guided"),
        help="patch centres: uniform in the region (default), guided by a first pass (training.research), "
        "or the oracle on the visible mask (needs --gt-region)",
    )
    p.add_argument(
        "--detector-models", type=Path, default=None, metavar="DIR",
        help="detect with the object's patch network in DIR: needed by holistic baselines (or --gt-region); "
        "patch networks then share that detection",
    )  # fmt: skip
    p.add_argument(
        "--sensor", default="", metavar="NAME[,NAME...]|all",
        help=f"apply these camera effects (training.sensor: {', '.join(EFFECTS)}) to every test image before "
        "estimation, parameters drawn per frame from training.sensor.SensorConfig (default: none)",
    )  # fmt: skip
    p.add_argument("--sensor-seed", type=int, default=0, help="seed of the sensor effects' draws (default: 0)")
    add_pipeline_arguments(p)
    p.add_argument("--plots", action="store_true", help=f"also write {' and '.join(PLOT_FILES)} (accuracy curves)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(list(argv))
    args.pipeline, args.warp_subpixel = pipeline_from_args(p, args)
    try:
        args.sensor = parse_effects(args.sensor) if args.sensor else ()
    except UnknownEffectError as exc:
        p.error(str(exc))
    return args


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    names = tuple(n for arg in args.objects for n in arg.split(",") if n)
    config = EvalConfig(
        split=args.split,
        objects=names,
        num_patches=args.num_patches,
        seed=args.seed,
        limit=args.limit,
        gt_region=args.gt_region,
        max_model_points=args.max_model_points,
        vsd=not args.no_vsd,
        pipeline=args.pipeline,
        rules=ResearchRules(
            aggregation=args.aggregation,
            pose_rule=args.pose_rule,
            sampling="guided" if args.sampling == "guided" else "uniform",
            warp_subpixel=args.warp_subpixel,
        ),
        progress=not args.no_progress,
        sensor=args.sensor,
        sensor_seed=args.sensor_seed,
        sampling="uniform" if args.sampling == "guided" else args.sampling,
    )
    try:
        report = evaluate_split(args.dataset, args.models, args.out, config, args.detector_models)
    except EvaluationError as exc:
        print(f"patchpose eval: {exc}", file=sys.stderr)
        return 2
    if args.plots:
        from training.plots import write_eval_plots  # matplotlib only when asked for

        write_eval_plots(args.out)
    print(f"{summary_line(report['overall']['summary'])}; wrote {args.out}")
    return 0


def _fmt(v: float | None) -> str:
    return "null" if v is None else f"{v:.3f}"


def summary_line(o: dict[str, Any]) -> str:
    """The line ``patchpose eval`` prints of a summary (:func:`training.eval.stats.summarise`)."""
    ar = f"AR {_fmt(o['ar'])} (VSD {_fmt(o['ar_vsd'])}, MSSD {_fmt(o['ar_mssd'])}, MSPD {_fmt(o['ar_mspd'])})"
    if o["ar_vsd"] is None and o["n_instances"]:
        ar += " [no VSD: the split has no depth, or --no-vsd]"
    return (
        f"{o['n_instances']} instances: 2D-5px {_fmt(o['proj_2d_5px'])}, AD{{D|I}}-10% {_fmt(o['add_adi_10pct'])}, "
        f"AUC ADD(-S) {_fmt(o['auc_add_adi_10cm'])}, AUC ADD-S {_fmt(o['auc_adds_10cm'])}, {ar}"
    )
