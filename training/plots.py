"""Accuracy-threshold curves, like the paper's Figs. 6 and 7, from ``patchpose eval``'s ``curves.json``.

Two metrics: the fraction of test instances whose 2D reprojection error is below a threshold of 0-50 px
(``"2d"``), and whose AD{D|I} error is below a fraction 0-0.5 of the object's diameter (``"add"``).
The data functions (:func:`bin_series`, :func:`method_series`) turn a ``curves.json`` into :class:`Series`;
the drawing functions put series into panels of a PNG (matplotlib's Agg canvas, no display needed):

* :func:`plot_bins`: one line per occlusion bin (and one for all instances) of one evaluation;
  ``patchpose eval --plots`` writes ``curves_2d.png`` and ``curves_add.png`` with it (:func:`write_eval_plots`);
* :func:`plot_comparison`: several evaluations (methods) overlaid, one panel per occlusion bin and a row per
  metric; ``patchpose plot-curves --eval DIR [DIR ...] --labels A B --out PNG``;
* :func:`plot_calibration`: from ``metrics.json``'s ``calibration``, per object the accuracy of the poses with
  score >= s and their coverage vs s (top row), and the reliability bins of the score (bottom row);
  ``patchpose eval --plots`` writes it as ``calibration.png`` when the metrics have calibration.

Each panel is :data:`PANEL_IN` inches at :data:`DPI`, so a figure of ``rows x cols`` panels is
``cols * PANEL_IN[0] * DPI`` by ``rows * PANEL_IN[1] * DPI`` pixels.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from training.eval.report import CALIBRATION_PLOT_FILE, CURVES_FILE, METRICS_FILE, PLOT_FILES

PANEL_IN = (4.8, 3.6)
"""Size (width, height) of one panel in inches."""
DPI = 100
ALL = "all"
"""Name of the subset of all instances, next to the occlusion bins."""
CALIBRATION_RATES = {"proj_2d_5px": "2D < 5 px", "add_adi_10pct": "AD{D|I} < 10 %"}
"""The rates of a calibration entry (``training.eval.calibration.calibration``) and their legend labels."""


class PlotError(ValueError):
    """A ``curves.json`` lacks what a plot needs (an object, per-occlusion curves) or the arguments disagree."""


@dataclass(frozen=True)
class CurveMetric:
    """Where a metric's curve lives in ``curves.json`` and how to label it."""

    key: str
    thresholds_key: str
    xlabel: str
    ylabel: str
    file: str


METRICS: dict[str, CurveMetric] = {
    "2d": CurveMetric(
        "proj_2d", "thresholds_px", "2D reprojection threshold (px)", "fraction with 2D error below", PLOT_FILES[0]
    ),
    "add": CurveMetric(
        "add_adi",
        "thresholds_diameter",
        "AD{D|I} threshold (fraction of the diameter)",
        "fraction with AD{D|I} below",
        PLOT_FILES[1],
    ),
}


@dataclass(frozen=True)
class Series:
    """One curve: accuracy (T,) in [0, 1] at thresholds (T,) (px or fraction of the diameter) over ``n`` instances."""

    label: str
    thresholds: NDArray[np.float64]
    accuracy: NDArray[np.float64]
    n: int

    def value_at(self, threshold: float) -> float:
        """Accuracy at the largest tabulated threshold ``<= threshold`` (the step curve)."""
        i = int(np.searchsorted(self.thresholds, threshold, side="right")) - 1
        if i < 0:
            raise ValueError(f"threshold {threshold} is below the curve's first threshold {self.thresholds[0]}")
        return float(self.accuracy[i])


def read_curves(eval_dir: Path) -> dict[str, Any]:
    """The ``curves.json`` of an evaluation output directory."""
    path = Path(eval_dir) / CURVES_FILE
    if not path.is_file():
        raise PlotError(f"no {CURVES_FILE} in {eval_dir} (run patchpose eval --out {eval_dir})")
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def subsets(curves: Mapping[str, Any], obj: str | None = None) -> dict[str, Mapping[str, Any] | None]:
    """``{"all": curves, <bin name>: curves or None, ...}`` of one object (``None``: pooled over objects)."""
    by_occ = curves.get("by_occlusion")
    if by_occ is None:
        raise PlotError(
            f"{CURVES_FILE} has no per-occlusion curves (written before they existed): re-run patchpose eval"
        )
    if obj is None:
        return {ALL: curves["overall"], **by_occ["overall"]}
    if obj not in curves["objects"]:
        raise PlotError(f"no object {obj!r} in {CURVES_FILE} (found {sorted(curves['objects'])})")
    return {ALL: curves["objects"][obj], **by_occ["objects"][obj]}


def _series(label: str, curve: Mapping[str, Any], metric: str) -> Series:
    m = METRICS[metric]
    c = curve[m.key]
    return Series(
        label,
        np.asarray(c[m.thresholds_key], dtype=np.float64),
        np.asarray(c["accuracy"], dtype=np.float64),
        int(curve["n_instances"]),
    )


def bin_series(curves: Mapping[str, Any], metric: str, obj: str | None = None) -> list[Series]:
    """One :class:`Series` for all instances, then one per non-empty occlusion bin (in the file's order)."""
    return [_series(name, c, metric) for name, c in subsets(curves, obj).items() if c is not None]


def method_series(
    evaluations: Sequence[tuple[str, Mapping[str, Any]]], metric: str, subset: str = ALL, obj: str | None = None
) -> list[Series]:
    """One :class:`Series` per labelled evaluation for ``subset`` (``"all"`` or a bin name); empty ones skipped."""
    out = []
    for label, curves in evaluations:
        c = subsets(curves, obj).get(subset)
        if c is not None:
            out.append(_series(label, c, metric))
    return out


def nonempty_subsets(evaluations: Sequence[Mapping[str, Any]], obj: str | None = None) -> list[str]:
    """Subset names (``"all"`` first, then bins in file order) non-empty in at least one evaluation."""
    names: list[str] = []
    for curves in evaluations:
        for name, c in subsets(curves, obj).items():
            if c is not None and name not in names:
                names.append(name)
    return names


def draw_panel(ax: Axes, series: Sequence[Series], metric: str, title: str, colours: Sequence[Any]) -> None:
    """Step curves of ``series`` (one colour each) on ``ax``, labelled with their instance counts."""
    m = METRICS[metric]
    for s, colour in zip(series, colours, strict=True):
        ax.step(s.thresholds, s.accuracy, where="post", color=colour, label=f"{s.label} (n={s.n})")
    ax.set_xlim(0.0, float(max((s.thresholds[-1] for s in series), default=1.0)))
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel(m.xlabel)
    ax.set_ylabel(m.ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if series:
        ax.legend(fontsize="small", loc="lower right")


def figure(rows: int, cols: int) -> tuple[Figure, NDArray[Any]]:
    """``rows x cols`` panels of :data:`PANEL_IN` at :data:`DPI` on an Agg canvas: the figure and its axes."""
    fig = Figure(figsize=(cols * PANEL_IN[0], rows * PANEL_IN[1]), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False))
    return fig, axes


def save(fig: Figure, out_png: Path) -> Path:
    """Write ``fig`` as a PNG (its parent folders made) at its own size; returns the path."""
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, format="png")
    return out


def subset_colours(names: Sequence[str]) -> dict[str, Any]:
    """Black for all instances, and for the bins (in order, light to heavy occlusion) viridis colours."""
    bins = [n for n in names if n != ALL]
    cmap = colormaps["viridis"]
    return {ALL: "black", **{b: cmap(x) for b, x in zip(bins, np.linspace(0.0, 0.9, len(bins)), strict=True)}}


def plot_bins(curves: Mapping[str, Any], metric: str, out_png: Path, objects: Sequence[str | None] = (None,)) -> Path:
    """One panel per entry of ``objects`` (``None``: all objects pooled), one line per occlusion bin; a PNG."""
    fig, axes = figure(1, len(objects))
    for ax, obj in zip(axes[0], objects, strict=True):
        colour_of = subset_colours(list(subsets(curves, obj)))
        series = bin_series(curves, metric, obj)
        title = obj if obj is not None else "all objects"
        draw_panel(ax, series, metric, title, [colour_of[s.label] for s in series])
    return save(fig, out_png)


def plot_comparison(
    evaluations: Sequence[tuple[str, Mapping[str, Any]]],
    out_png: Path,
    metrics: Sequence[str] = ("2d", "add"),
    obj: str | None = None,
    only: Sequence[str] = (),
) -> Path:
    """Evaluations (label, curves) overlaid: a row per metric, a panel per subset non-empty in any (or only the
    subsets named in ``only``, in that order, each non-empty in some evaluation); a PNG."""
    if not evaluations:
        raise PlotError("nothing to compare")
    names = nonempty_subsets([c for _, c in evaluations], obj)
    if only:
        missing = [n for n in only if n not in names]
        if missing:
            raise PlotError(f"no evaluation has instances in subsets {missing} (non-empty: {names})")
        names = list(only)
    labels = [label for label, _ in evaluations]
    if len(set(labels)) != len(labels):
        raise PlotError(f"labels must be unique, got {labels}")
    tab = colormaps["tab10"]
    colour_of = {label: tab(i % 10) for i, label in enumerate(labels)}
    fig, axes = figure(len(metrics), len(names))
    for row, metric in zip(axes, metrics, strict=True):
        for ax, subset in zip(row, names, strict=True):
            series = method_series(evaluations, metric, subset, obj)
            draw_panel(ax, series, metric, f"{obj or 'all objects'}: {subset}", [colour_of[s.label] for s in series])
    return save(fig, out_png)


def read_metrics(eval_dir: Path) -> dict[str, Any] | None:
    """The ``metrics.json`` of an evaluation output directory; ``None`` when it has none."""
    path = Path(eval_dir) / METRICS_FILE
    if not path.is_file():
        return None
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def calibration_of(metrics: Mapping[str, Any], obj: str | None = None) -> Mapping[str, Any] | None:
    """The ``calibration`` entry of one object of a ``metrics.json`` (``None``: pooled over objects); ``None``
    when the object had no pose or the metrics predate calibration."""
    if obj is None:
        part = metrics["overall"]
    elif obj in metrics["objects"]:
        part = metrics["objects"][obj]
    else:
        raise PlotError(f"no object {obj!r} in {METRICS_FILE} (found {sorted(metrics['objects'])})")
    cal: Mapping[str, Any] | None = part.get("calibration")
    return cal


def _rate(rows: Sequence[Mapping[str, Any]], key: str) -> NDArray[np.float64]:
    """A rate (R,) of calibration rows, NaN (not drawn) where it is ``None``."""
    return np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=np.float64)


def draw_calibration(ax: Axes, cal: Mapping[str, Any], title: str) -> None:
    """Accuracy (per rate) of the poses with score >= s and their coverage of all instances, vs s, on ``ax``."""
    rows = cal["thresholds"]
    s = np.array([r["min_score"] for r in rows], dtype=np.float64)
    tab = colormaps["tab10"]
    for i, (key, label) in enumerate(CALIBRATION_RATES.items()):
        ax.plot(s, _rate(rows, key), marker="o", color=tab(i), label=f"accuracy, {label}")
    ax.plot(s, _rate(rows, "coverage"), marker="s", linestyle="--", color="black", label="coverage")
    auc = cal["roc_auc_proj_2d_5px"]
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("pose score threshold s")
    ax.set_ylabel("fraction (poses with score >= s)")
    ax.set_title(f"{title}: ROC AUC 2D {'n/a' if auc is None else f'{auc:.2f}'} (n={cal['n_instances']})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="lower left")


def draw_reliability(ax: Axes, cal: Mapping[str, Any], title: str) -> None:
    """The reliability bins: per score bin, a bar per rate (its accuracy) labelled with the bin's pose count."""
    bins = cal["bins"]
    lo = np.array([b["min_score"] for b in bins], dtype=np.float64)
    hi = np.array([b["max_score"] for b in bins], dtype=np.float64)
    width = (hi - lo) / (len(CALIBRATION_RATES) + 1)
    tab = colormaps["tab10"]
    for i, (key, label) in enumerate(CALIBRATION_RATES.items()):
        ax.bar(lo + (i + 0.5) * width, _rate(bins, key), width=width, align="edge", color=tab(i), label=label)
    for b, x in zip(bins, (lo + hi) / 2, strict=True):
        ax.text(x, 1.01, str(b["n_poses"]), ha="center", va="bottom", fontsize="x-small")
    ax.plot([0.0, 1.0], [0.0, 1.0], linestyle=":", color="grey", label="accuracy = score")
    ax.set_xlim(float(lo[0]), float(hi[-1]))
    ax.set_ylim(0.0, 1.3)  # room above 1 for the counts and the legend
    ax.set_yticks(np.linspace(0.0, 1.0, 6))
    ax.set_xlabel("pose score bin (poses per bin above the bars)")
    ax.set_ylabel("accuracy in the bin")
    ax.set_title(f"{title}: reliability")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize="small", loc="upper center", ncols=len(CALIBRATION_RATES) + 1)


def plot_calibration(metrics: Mapping[str, Any], out_png: Path, objects: Sequence[str | None] = (None,)) -> Path:
    """A column per entry of ``objects`` (``None``: all objects pooled) with calibration: :func:`draw_calibration`
    above :func:`draw_reliability`; a PNG."""
    cals = [(obj, calibration_of(metrics, obj)) for obj in objects]
    present = [(obj, cal) for obj, cal in cals if cal is not None]
    if len(present) < len(cals):
        missing = [obj or "all objects" for obj, cal in cals if cal is None]
        raise PlotError(f"no calibration for {missing} in {METRICS_FILE} (no pose, or re-run patchpose eval)")
    fig, axes = figure(2, len(objects))
    for col, (obj, cal) in enumerate(present):
        title = obj if obj is not None else "all objects"
        draw_calibration(axes[0, col], cal, title)
        draw_reliability(axes[1, col], cal, title)
    return save(fig, out_png)


def write_eval_plots(eval_dir: Path) -> list[Path]:
    """``curves_2d.png`` and ``curves_add.png`` in ``eval_dir`` from its ``curves.json``: a panel for all objects
    pooled, and one per object when there are several; then ``calibration.png`` (:func:`plot_calibration`) for
    those of them with calibration in its ``metrics.json``, when there are any."""
    curves = read_curves(eval_dir)
    names = sorted(curves["objects"])
    objects: list[str | None] = [None, *names] if len(names) > 1 else [names[0]] if names else [None]
    written = [plot_bins(curves, metric, Path(eval_dir) / m.file, objects) for metric, m in METRICS.items()]
    metrics = read_metrics(eval_dir)
    if metrics is not None:
        calibrated = [obj for obj in objects if calibration_of(metrics, obj) is not None]
        if calibrated:
            written.append(plot_calibration(metrics, Path(eval_dir) / CALIBRATION_PLOT_FILE, calibrated))
    return written


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="patchpose plot-curves", description="Overlay the accuracy curves of several evaluations in one PNG."
    )
    p.add_argument("--eval", type=Path, nargs="+", required=True, metavar="DIR", help="patchpose eval --out dirs")
    p.add_argument("--labels", nargs="+", default=None, help="one label per DIR (default: the folder names)")
    p.add_argument("--out", type=Path, required=True, help="output PNG")
    p.add_argument("--object", default=None, help="one object's curves (default: all objects pooled)")
    p.add_argument("--metrics", nargs="+", choices=sorted(METRICS), default=["2d", "add"], help="rows of the figure")
    p.add_argument(
        "--subsets", nargs="+", default=[], metavar="NAME",
        help='panels: "all" and/or occlusion bins such as "40-60 %%" (default: every non-empty one)',
    )  # fmt: skip
    return p.parse_args(list(argv))


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    labels = args.labels if args.labels is not None else [d.name for d in args.eval]
    try:
        if len(labels) != len(args.eval):
            raise PlotError(f"{len(labels)} labels for {len(args.eval)} evaluations")
        evaluations = [(label, read_curves(d)) for label, d in zip(labels, args.eval, strict=True)]
        out = plot_comparison(evaluations, args.out, args.metrics, args.object, args.subsets)
    except PlotError as exc:
        print(f"patchpose plot-curves: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


__all__ = [
    "CALIBRATION_RATES",
    "METRICS",
    "CurveMetric",
    "PlotError",
    "Series",
    "bin_series",
    "calibration_of",
    "draw_calibration",
    "draw_panel",
    "draw_reliability",
    "figure",
    "main",
    "method_series",
    "nonempty_subsets",
    "plot_bins",
    "plot_calibration",
    "plot_comparison",
    "read_curves",
    "read_metrics",
    "save",
    "subset_colours",
    "subsets",
    "write_eval_plots",
]
