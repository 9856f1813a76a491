"""The files of one evaluation: ``metrics.json`` and ``curves.json`` assembled from its instance results, and
``results.csv`` (:mod:`training.eval.results_csv`); what ``--plots`` draws from them (:mod:`training.plots`).

``metrics.json``: per object and overall (pooled over instances), the summary of
:func:`training.eval.stats.summarise`, the same broken down by occlusion bins
(:data:`training.eval.stats.OCCLUSION_BINS`) and the score calibration
(:func:`training.eval.calibration.calibration`); the configuration, the machine
(:func:`training.environment.describe`) and notes on the rates and the BOP 2019 recalls (whether VSD was
computed). ``curves.json``: accuracy-threshold curves and the BOP 2019 recalls per threshold
(:func:`training.eval.stats.curves`) per object and overall, and under ``by_occlusion`` the same per occlusion bin.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from training import bop19, environment
from training.bop import BopDataset
from training.eval.calibration import calibration
from training.eval.config import EvalConfig
from training.eval.estimators import EvalModel
from training.eval.results_csv import RESULTS_FILE, ResultRow, write_results_csv
from training.eval.scoring import InstanceResult
from training.eval.stats import OCCLUSION_BINS, breakdown, curves, curves_by_occlusion, summarise

METRICS_FILE = "metrics.json"
CURVES_FILE = "curves.json"
HEADLINE_RATES = {"proj_2d_5px": "2D < 5 px", "add_adi_10pct": "AD{D|I} < 10 %"}
"""The summary's two accuracy rates (``metrics.json``), with the labels the benchmark tables print."""
BOP19_LABELS = {"ar": "AR", "auc_add_adi_10cm": "AUC ADD(-S) (0-10 cm)"}
"""The summary's BOP 2019 AR and the paper's ADD(-S) AUC, with the labels the benchmark tables print."""
PLOT_FILES = ("curves_2d.png", "curves_add.png")
"""What ``--plots`` writes next to ``curves.json``: 2D and AD{D|I} accuracy curves per occlusion bin."""
CALIBRATION_PLOT_FILE = "calibration.png"
"""What ``--plots`` also writes when ``metrics.json`` has calibration: accuracy and coverage vs the pose score."""


@dataclass
class Evaluation:
    """Everything one evaluation produced."""

    results: list[InstanceResult]
    rows: list[ResultRow]
    metrics: dict[str, Any]
    curves: dict[str, Any]


def assemble_evaluation(
    dataset: BopDataset,
    models: Sequence[EvalModel],
    config: EvalConfig,
    results: list[InstanceResult],
    rows: list[ResultRow],
    model_points: dict[int, int] | None = None,
) -> Evaluation:
    """The :class:`Evaluation` of ``models`` run on ``dataset`` with ``config``: ``results`` (every instance of every
    model's object in the evaluated frames) and ``rows`` (every returned pose) with their ``metrics.json`` and
    ``curves.json`` contents. Every model's object must be in ``dataset.models_info``. ``model_points``: per obj
    id, how many model points the errors used (reported per object)."""
    per_object = {}
    per_object_curves = {}
    per_object_occlusion_curves = {}
    for m in models:
        mine = [r for r in results if r.model == m.meta.name]
        per_object[m.meta.name] = {
            "obj_id": m.meta.obj_id,
            "diameter_mm": dataset.models_info[m.meta.obj_id].diameter_mm,
            "symmetric": m.symmetric,
            "metric_3d": "ADI" if m.symmetric else "ADD",
            "model_points": None if model_points is None else model_points.get(m.meta.obj_id),
            "rescale": m.meta.rescale.model_dump() if m.rescaled and m.meta.rescale is not None else None,
            "rescaled_poses": sum(r.pose is not None and r.pose.rescaled for r in mine),
            "corner_noise": m.meta.corner_noise.model_dump() if m.weighted and m.meta.corner_noise else None,
            "refined_poses": sum(r.pose is not None and r.pose.refined for r in mine) if m.refined else None,
            "summary": summarise(mine),
            "by_occlusion": breakdown(mine),
            "calibration": calibration(mine),
        }
        per_object_curves[m.meta.name] = curves(mine)
        per_object_occlusion_curves[m.meta.name] = curves_by_occlusion(mine)
    report = {
        "split": config.split,
        "config": {
            "num_patches": config.num_patches,
            "seed": config.seed,
            "limit": config.limit,
            "gt_region": config.gt_region,
            "sampling": config.sampling,
            "max_model_points": config.max_model_points,
            "model_points": "every vertex" if config.max_model_points is None else f"<= {config.max_model_points}",
            "vsd": config.vsd,
            "sensor": list(config.sensor),
            "sensor_seed": config.sensor_seed,
            "bop19": {
                "mssd_thresholds_diameter": bop19.MSSD_THRESHOLDS_DIAMETER.tolist(),
                "mspd_thresholds_px_at_640": bop19.MSPD_THRESHOLDS_PX.tolist(),
                "vsd_delta_mm": bop19.VSD_DELTA_MM,
                "vsd_taus_diameter": bop19.VSD_TAUS_DIAMETER.tolist(),
                "vsd_thetas": bop19.VSD_THETAS.tolist(),
                "max_sym_disc_step": bop19.MAX_SYM_DISC_STEP,
            },
            "pipeline": asdict(config.pipeline),
            "research": asdict(config.rules),
        },
        "environment": environment.describe(),
        "notes": {
            "rates": "fractions in [0, 1] of ground-truth instances; a missing pose is a failure (infinite error)",
            "proj_2d_5px": "mean 2D reprojection error of the model points < 5 px",
            "add_adi_10pct": "ADD (ADI for symmetric models) < 10 % of the dataset's diameter",
            "auc_add_adi_10cm": (
                "AUC ADD(-S), the PoseCNN / PVNet YCB-Video AUC: area under the accuracy curve of ADD (ADI = ADD-S "
                "for symmetric models) for thresholds 0-100 mm, normalised: perfect = 1.0"
            ),
            "auc_adds_10cm": (
                "AUC ADD-S: area under the ADI (ADD-S) accuracy curve of every model, symmetric or not, for "
                "thresholds 0-100 mm, normalised: perfect = 1.0"
            ),
            "model_points": "the point-based errors use every vertex of the dataset's model unless max_model_points",
            "ar": (
                "BOP 2019 average recall: the mean of ar_vsd, ar_mssd, ar_mspd (the BOP toolkit's eval_bop19_pose); "
                "each the mean recall over its thresholds, MSSD and MSPD minimised over the models_info symmetries, "
                "recall over every ground-truth instance (the pose matched by AD{D|I}), a missing pose a miss"
            ),
            "ar_mssd": "MSSD < k x diameter, k = 0.05, 0.10, ..., 0.50",
            "ar_mspd": "MSPD < k x width / 640 px, k = 5, 10, ..., 50",
            "ar_vsd": vsd_note(config, results),
            "errors": "mean / median over the instances that received a pose",
            "timing_ms": "per instance, of the estimator call that produced its pose",
            "calibration": (
                "pose score vs correctness: per min_score s, coverage (poses with score >= s over all instances) "
                "and the rates among them; reliability bins of the score; ROC AUC of score vs 2D-5px correctness"
            ),
        },
        "occlusion_bins": [asdict(b) for b in OCCLUSION_BINS],
        "objects": per_object,
        "overall": {
            "summary": summarise(results),
            "by_occlusion": breakdown(results),
            "calibration": calibration(results),
        },
    }
    return Evaluation(
        results=results,
        rows=rows,
        metrics=report,
        curves={
            "objects": per_object_curves,
            "overall": curves(results),
            "by_occlusion": {
                "objects": per_object_occlusion_curves,
                "overall": curves_by_occlusion(results),
            },
        },
    )


def vsd_note(config: EvalConfig, results: Sequence[InstanceResult]) -> str:
    """``metrics.json``'s note on ``ar_vsd``: its definition, or why it (and so ``ar``) is null."""
    if not config.vsd:
        return "null: VSD skipped (patchpose eval --no-vsd), so ar is null too"
    missing = sum(r.vsd is None for r in results)
    if missing:
        return (
            f"null: the frames of {missing} of {len(results)} instances have no depth image (<scene>/depth/), so ar "
            "is null too; render the split with patchpose synth --depth"
        )
    return (
        "VSD < theta, theta = 0.05, ..., 0.50, at each misalignment tolerance tau = 0.05, ..., 0.50 x diameter "
        "(vsd_normalized_by_diameter), delta = 15 mm, averaged over the 100 (tau, theta) pairs: the model rendered "
        "alone at the estimated and the true pose against the split's depth image (bop19 visibility masks)"
    )


def write_evaluation(evaluation: Evaluation, out_dir: Path) -> None:
    """``results.csv``, ``metrics.json`` and ``curves.json`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_results_csv(evaluation.rows, out / RESULTS_FILE)
    (out / METRICS_FILE).write_text(json.dumps(evaluation.metrics, indent=2, allow_nan=False) + "\n")
    (out / CURVES_FILE).write_text(json.dumps(evaluation.curves, allow_nan=False) + "\n")
