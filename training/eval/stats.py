"""Statistics of a set of instance results: the summary, its breakdown by occlusion, accuracy curves.

Rates are fractions in [0, 1] of the ground-truth instances (an instance without a pose is a failure at every
threshold); mean / median errors are over the instances that received a pose. The BOP 2019 average recalls
(:mod:`training.bop19`) pool the instances as the toolkit does: each recall is over every instance of the set.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from training import bop19, metrics
from training.eval.scoring import InstanceResult

TIMING_STAGES = ("detect", "infer", "accumulate", "pnp", "refine")
"""Stages of :class:`service.pipeline.timing.Timings` reported in ``timing_ms`` (fields ``<stage>_ms``)."""


@dataclass(frozen=True)
class OcclusionBin:
    """Instances with ``min_visib <= visib_fract < max_visib`` (``max_visib == 1`` includes 1), named by the
    occlusion fraction ``1 - visib_fract``."""

    name: str
    min_visib: float
    max_visib: float

    def contains(self, visib_fract: float) -> bool:
        return self.min_visib <= visib_fract < self.max_visib or (self.max_visib >= 1.0 and visib_fract >= 1.0)


OCCLUSION_BINS: tuple[OcclusionBin, ...] = (
    OcclusionBin("0 %", 0.99, 1.0),
    OcclusionBin("0-20 %", 0.8, 0.99),
    OcclusionBin("20-40 %", 0.6, 0.8),
    OcclusionBin("40-60 %", 0.4, 0.6),
    OcclusionBin("60-80 %", 0.2, 0.4),
    OcclusionBin("80-100 %", 0.0, 0.2),
)
"""Occlusion bins of the breakdown, on ``visib_fract``: the bins 0.8-1.0, 0.6-0.8, ..., 0.0-0.2 named by occlusion,
with the unoccluded instances (``visib_fract >= 0.99``) split off 0.8-1.0 as "0 %". They cover [0, 1] without
overlap."""


def _stats(values: Sequence[float]) -> dict[str, float] | None:
    """Mean and median of finite values, ``None`` when there are none."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "median": float(np.median(v))}


def _percentiles(values_ms: Sequence[float]) -> dict[str, float] | None:
    v = np.asarray(values_ms, dtype=np.float64)
    if v.size == 0:
        return None
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {"mean": float(v.mean()), "p50": float(p50), "p90": float(p90), "p99": float(p99)}


AR_KEYS = ("ar", "ar_vsd", "ar_mssd", "ar_mspd")
"""The summary's BOP 2019 average recalls: AR and its three parts."""
RATE_KEYS = ("pose_rate", "detection_rate", "proj_2d_5px", "add_adi_10pct", "auc_add_adi_10cm", "auc_adds_10cm")
"""The summary's rates and AUCs (fractions in [0, 1])."""


def average_recalls(results: Sequence[InstanceResult]) -> dict[str, float | None]:
    """BOP 2019's ``ar_mssd``, ``ar_mspd``, ``ar_vsd`` and ``ar`` of a set of instance results (all ``None`` when
    empty); ``ar_vsd`` and ``ar`` are ``None`` unless every instance has its VSD errors."""
    if not results:
        return dict.fromkeys(AR_KEYS)
    ar_mssd = bop19.average_recall(recalls_mssd(results))
    ar_mspd = bop19.average_recall(recalls_mspd(results))
    vsd = recalls_vsd(results)
    ar_vsd = None if vsd is None else bop19.average_recall(vsd)
    return {"ar": bop19.ar(ar_vsd, ar_mssd, ar_mspd), "ar_vsd": ar_vsd, "ar_mssd": ar_mssd, "ar_mspd": ar_mspd}


def recalls_mssd(results: Sequence[InstanceResult]) -> NDArray[np.float64]:
    """MSSD recall (10,) of a non-empty set at :data:`training.bop19.MSSD_THRESHOLDS_DIAMETER`."""
    return bop19.recall_mssd([r.mssd_mm for r in results], [r.diameter_mm for r in results])


def recalls_mspd(results: Sequence[InstanceResult]) -> NDArray[np.float64]:
    """MSPD recall (10,) of a non-empty set at :data:`training.bop19.MSPD_THRESHOLDS_PX` (x width / 640)."""
    return bop19.recall_mspd([r.mspd_px for r in results], [r.image_width_px for r in results])


def recalls_vsd(results: Sequence[InstanceResult]) -> NDArray[np.float64] | None:
    """VSD recall (tau, theta) (10, 10) of a non-empty set; ``None`` when an instance has no VSD errors."""
    vsd = [r.vsd for r in results]
    if any(v is None for v in vsd):
        return None
    return bop19.recall_vsd(np.asarray(vsd, dtype=np.float64))


def summarise(results: Sequence[InstanceResult]) -> dict[str, Any]:
    """Rates, AUCs, average recalls, error statistics and timing percentiles of a set of instance results.

    Keys: ``n_instances``, ``n_images``, ``n_poses``, ``pose_rate`` (instances that got a pose),
    ``detection_rate`` (instances whose pose's region contains the centre of their visible box),
    ``proj_2d_5px``, ``add_adi_10pct`` (AD{D|I} < 10 % of the diameter), ``auc_add_adi_10cm`` (the AUC of
    ADD(-S): ADD, or ADI for a symmetric object, 0-10 cm), ``auc_adds_10cm`` (the AUC of ADI for every object),
    BOP 2019's ``ar``, ``ar_vsd``, ``ar_mssd``, ``ar_mspd`` (:func:`average_recalls`), ``errors`` (mean /
    median over posed instances: ``proj_2d_px``, ``add_adi_mm``, ``add_mm``, ``adi_mm``, ``rot_deg``,
    ``trans_mm``, ``mssd_mm``, ``mspd_px``) and ``timing_ms`` (mean, p50, p90, p99 over instances of the
    estimator call that produced each: ``total`` wall time and the estimator's ``detect``, ``infer``,
    ``accumulate``, ``pnp`` stages). Rates, recalls, errors and timings are ``None`` for an empty set.
    """
    n = len(results)
    posed = [r for r in results if r.pose is not None]
    summary: dict[str, Any] = {
        "n_instances": n,
        "n_images": len({(r.scene_id, r.im_id) for r in results}),
        "n_poses": len(posed),
    }
    if n == 0:
        rates: dict[str, float | None] = dict.fromkeys((*RATE_KEYS, *AR_KEYS))
        return {**summary, **rates, "errors": None, "timing_ms": None}
    proj = [r.proj_2d_px for r in results]
    rel_3d = [r.add_or_adi_mm / r.diameter_mm for r in results]
    summary |= {
        "pose_rate": len(posed) / n,
        "detection_rate": sum(r.detected for r in results) / n,
        "proj_2d_5px": metrics.accuracy(proj, metrics.PROJ_2D_THRESHOLD_PX),
        "add_adi_10pct": metrics.accuracy(rel_3d, metrics.ADD_THRESHOLD_DIAMETER),
        "auc_add_adi_10cm": metrics.auc_add_adi([r.add_or_adi_mm for r in results]),
        "auc_adds_10cm": metrics.auc_adds([r.adi_mm for r in results]),
        **average_recalls(results),
        "errors": {
            "proj_2d_px": _stats(proj),
            "add_adi_mm": _stats([r.add_or_adi_mm for r in results]),
            "add_mm": _stats([r.add_mm for r in results]),
            "adi_mm": _stats([r.adi_mm for r in results]),
            "rot_deg": _stats([r.rot_deg for r in results]),
            "trans_mm": _stats([r.trans_mm for r in results]),
            "mssd_mm": _stats([r.mssd_mm for r in results]),
            "mspd_px": _stats([r.mspd_px for r in results]),
        },
    }
    timed = [(r.time_s, r.timings) for r in results if r.time_s is not None and r.timings is not None]
    summary["timing_ms"] = {
        "total": _percentiles([1000.0 * t for t, _ in timed]),
        **{stage: _percentiles([getattr(tm, f"{stage}_ms") for _, tm in timed]) for stage in TIMING_STAGES},
    }
    return summary


def breakdown(results: Sequence[InstanceResult], bins: Sequence[OcclusionBin] = OCCLUSION_BINS) -> dict[str, Any]:
    """:func:`summarise` of each occlusion bin, keyed by the bin's name."""
    return {b.name: summarise([r for r in results if b.contains(r.visib_fract)]) for b in bins}


def curves(results: Sequence[InstanceResult]) -> dict[str, Any] | None:
    """Accuracy-threshold curves (for plotting) of a set of instance results; ``None`` when empty."""
    if not results:
        return None
    return {
        "n_instances": len(results),
        "proj_2d": {
            "thresholds_px": metrics.PROJ_2D_CURVE_PX.tolist(),
            "accuracy": metrics.accuracy_curve([r.proj_2d_px for r in results], metrics.PROJ_2D_CURVE_PX).tolist(),
        },
        "add_adi": {
            "thresholds_diameter": metrics.ADD_CURVE_DIAMETER.tolist(),
            "accuracy": metrics.accuracy_curve(
                [r.add_or_adi_mm / r.diameter_mm for r in results], metrics.ADD_CURVE_DIAMETER
            ).tolist(),
        },
        "adds": {
            "thresholds_mm": metrics.ADDS_CURVE_MM.tolist(),
            "accuracy": metrics.accuracy_curve([r.adi_mm for r in results], metrics.ADDS_CURVE_MM).tolist(),
        },
        "add_adi_mm": {
            "thresholds_mm": metrics.ADDS_CURVE_MM.tolist(),
            "accuracy": metrics.accuracy_curve([r.add_or_adi_mm for r in results], metrics.ADDS_CURVE_MM).tolist(),
        },
        "bop19": bop19_recalls(results),
    }


def bop19_recalls(results: Sequence[InstanceResult]) -> dict[str, Any]:
    """BOP 2019's recall at each threshold of a non-empty set: ``mssd`` (10,), ``mspd`` (10,), ``vsd`` (tau x
    theta, 10 x 10; ``None`` when an instance has no VSD errors), with their thresholds."""
    vsd = recalls_vsd(results)
    return {
        "mssd": {
            "thresholds_diameter": bop19.MSSD_THRESHOLDS_DIAMETER.tolist(),
            "recall": recalls_mssd(results).tolist(),
        },
        "mspd": {"thresholds_px_at_640": bop19.MSPD_THRESHOLDS_PX.tolist(), "recall": recalls_mspd(results).tolist()},
        "vsd": None
        if vsd is None
        else {
            "taus_diameter": bop19.VSD_TAUS_DIAMETER.tolist(),
            "thetas": bop19.VSD_THETAS.tolist(),
            "recall": vsd.tolist(),
        },
    }


def curves_by_occlusion(
    results: Sequence[InstanceResult], bins: Sequence[OcclusionBin] = OCCLUSION_BINS
) -> dict[str, dict[str, Any] | None]:
    """:func:`curves` of each occlusion bin, keyed by the bin's name (``None`` for an empty bin)."""
    return {b.name: curves([r for r in results if b.contains(r.visib_fract)]) for b in bins}
