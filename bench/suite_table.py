"""Markdown tables of `patchpose eval` runs over the occlusion suite: one row per object and occluder kind.

Reads ``ROOT/<object>/<kind>_<bin>/metrics.json`` (the layout of the loop in ``docs/benchmark.md``) and prints,
per metric (2D < 5 px, AD{D|I} < 10 %, BOP 2019's AR and the paper's AUC ADD(-S)), the rate per occlusion bin and
the fraction of the unoccluded rate kept at 40-60 % (the benchmark issue's target: at least 0.8), then one table
of ``2D / AD{D|I} / AR`` cells, and per object the metrics pooled over the occluder kinds (a metric an
evaluation lacks, such as AR of a run without depth or from before it existed, reads "-")::

    python bench/suite_table.py runs/suite_preview_v3 --objects box duck can

With several roots (one per method, ``--labels`` naming them) the tables get a method column, a summary per
metric pools the occluder kinds (unoccluded, all occluded bins, 40-60 % and the fraction kept), a last table
says on which occluded cells the first method beats every other on both metrics, and ``--plot PNG`` draws
each metric against the occlusion bin, a panel per object, a line per method and occluder kind::

    python bench/suite_table.py runs/eq_eval/patch runs/eq_eval/bb8 runs/eq_eval/cpm \
        --labels patches bb8 cpm --objects box duck can --plot docs/benchmark/methods.png
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from training import metrics
from training.eval.report import BOP19_LABELS, HEADLINE_RATES, METRICS_FILE
from training.suite import KINDS, SUITE_BINS

METRICS = HEADLINE_RATES
"""The metrics the method comparison (wins, plot) is judged on."""
TABLE_METRICS = {**HEADLINE_RATES, **BOP19_LABELS}
"""The metrics tabulated: the headline rates, AR and the AUC ADD(-S)."""
CELL_METRICS = ("proj_2d_5px", "add_adi_10pct", "ar")
"""The metrics of the combined table's ``a / b / c`` cells."""
RETAINED_BIN = "40-60"


def rate(root: Path, obj: str, kind: str, bin_name: str, metric: str) -> float | None:
    """``metric`` of the evaluation ``root/obj/kind_bin`` (``None`` when it has no instance or lacks the metric)."""
    path = root / obj / f"{kind}_{bin_name}" / METRICS_FILE
    value: float | None = json.loads(path.read_text())["overall"]["summary"].get(metric)
    return value


def retained(rates: dict[str, float | None]) -> float | None:
    """The 40-60 % rate over the unoccluded one (``None`` when either is missing or the unoccluded is 0)."""
    return metrics.retained(rates.get(RETAINED_BIN), rates.get("0"))


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def table(root: Path, objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str], metric: str) -> str:
    """One Markdown table of ``metric``: rows object x kind, columns the bins and the 40-60 % retention."""
    head = "| object | occluders | " + " | ".join(f"{b} %" for b in bins) + " | kept at 40-60 % |"
    lines = [head, "|---|---|" + "---:|" * (len(bins) + 1)]
    for obj in objects:
        for kind in kinds:
            rates = {b: rate(root, obj, kind, b, metric) for b in bins}
            cells = " | ".join(_fmt(v) for v in rates.values())
            lines.append(f"| {obj} | {kind} | {cells} | {_fmt(retained(rates))} |")
    return "\n".join(lines) + "\n"


def combined_table(
    root: Path, objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str], metrics: Sequence[str]
) -> str:
    """One Markdown table of ``a / b / ...`` cells, one value per metric of ``metrics``; "kept" of the first."""
    head = "| object | occluders | " + " | ".join(f"{b} %" for b in bins) + " | kept at 40-60 % |"
    lines = [head, "|---|---|" + "---:|" * (len(bins) + 1)]
    for obj in objects:
        for kind in kinds:
            cells = [" / ".join(_fmt(rate(root, obj, kind, b, m)) for m in metrics) for b in bins]
            first = {b: rate(root, obj, kind, b, metrics[0]) for b in bins}
            lines.append(f"| {obj} | {kind} | " + " | ".join(cells) + f" | {_fmt(retained(first))} |")
    return "\n".join(lines) + "\n"


def comparison_table(
    roots: Mapping[str, Path], objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str], metric: str
) -> str:
    """:func:`table` of several methods (label -> root): rows object x kind x method."""
    head = "| object | occluders | method | " + " | ".join(f"{b} %" for b in bins) + " | kept at 40-60 % |"
    lines = [head, "|---|---|---|" + "---:|" * (len(bins) + 1)]
    for obj in objects:
        for kind in kinds:
            for label, root in roots.items():
                rates = {b: rate(root, obj, kind, b, metric) for b in bins}
                cells = " | ".join(_fmt(v) for v in rates.values())
                lines.append(f"| {obj} | {kind} | {label} | {cells} | {_fmt(retained(rates))} |")
    return "\n".join(lines) + "\n"


def _mean(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if known else None


def summary_table(
    roots: Mapping[str, Path], objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str], metric: str
) -> str:
    """Per object and method, ``metric`` pooled over the occluder kinds: unoccluded, every occluded bin, 40-60 %.

    Every cell of the suite holds the same number of images, so the mean of the cells' rates is the pooled rate;
    "kept" is the pooled 40-60 % rate over the pooled unoccluded one; a bin not in ``bins`` is never read ("-").
    """
    occluded = [b for b in bins if b != "0"]
    lines = [
        "| object | method | unoccluded | occluded (" + ", ".join(f"{b} %" for b in occluded) + ") | 40-60 % | kept |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for obj in objects:
        for label, root in roots.items():
            pooled = {
                b: _mean([rate(root, obj, k, b, metric) for k in kinds]) for b in ("0", RETAINED_BIN) if b in bins
            }
            occ = _mean([rate(root, obj, k, b, metric) for k in kinds for b in occluded])
            cells = [pooled.get("0"), occ, pooled.get(RETAINED_BIN), retained(pooled)]
            lines.append(f"| {obj} | {label} | " + " | ".join(_fmt(v) for v in cells) + " |")
    return "\n".join(lines) + "\n"


def beats(ours: float | None, other: float | None) -> bool:
    """``ours`` strictly above ``other`` (a missing rate beats nothing and is beaten by nothing)."""
    return ours is not None and other is not None and ours > other


def wins_table(roots: Mapping[str, Path], objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str]) -> str:
    """Per object and kind, the occluded bins where the first method beats every other on every metric."""
    first, *others = roots
    occluded = [b for b in bins if b != "0"]
    lines = [
        f"| object | occluders | occluded bins where {first} beats {', '.join(others)} on "
        + " and ".join(METRICS.values())
        + " |",
        "|---|---|---|",
    ]
    won = 0
    for obj in objects:
        for kind in kinds:
            cells = []
            for b in occluded:
                if all(
                    beats(rate(roots[first], obj, kind, b, m), rate(roots[o], obj, kind, b, m))
                    for o in others
                    for m in METRICS
                ):
                    cells.append(f"{b} %")
            won += len(cells)
            lines.append(f"| {obj} | {kind} | {', '.join(cells) or 'none'} |")
    total = len(objects) * len(kinds) * len(occluded)
    return "\n".join(lines) + f"\n\n{first} beats every other method on {won} of {total} occluded cells.\n"


def plot(
    roots: Mapping[str, Path],
    objects: Sequence[str],
    kinds: Sequence[str],
    bins: Sequence[str],
    out_png: Path,
) -> Path:
    """Each metric (row) against the occlusion bin, a panel per object, a line per method (colour) and kind."""
    fig = Figure(figsize=(4.0 * len(objects), 3.2 * len(METRICS)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(METRICS), len(objects), squeeze=False)
    styles = ["-", "--", ":", "-."]
    for r, (metric, title) in enumerate(METRICS.items()):
        for c, obj in enumerate(objects):
            ax = axes[r, c]
            for i, (label, root) in enumerate(roots.items()):
                for j, kind in enumerate(kinds):
                    ys = [rate(root, obj, kind, b, metric) for b in bins]
                    ax.plot(
                        range(len(bins)),
                        [float("nan") if y is None else y for y in ys],
                        color=f"C{i}",
                        linestyle=styles[j % len(styles)],
                        marker="o",
                        label=f"{label}, {kind}",
                    )
            ax.set_xticks(range(len(bins)), [f"{b} %" for b in bins])
            ax.set_ylim(0.0, 1.0)
            ax.set_xlabel("occluded fraction")
            ax.set_ylabel(title)
            ax.set_title(obj)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize="small")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100)
    return out_png


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("roots", type=Path, nargs="+", help="ROOT/<object>/<kind>_<bin>/metrics.json, one per method")
    p.add_argument("--labels", nargs="+", default=None, help="method names, one per root (default: the roots)")
    p.add_argument("--objects", nargs="+", required=True)
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    p.add_argument("--bins", nargs="+", default=list(SUITE_BINS), choices=list(SUITE_BINS))
    p.add_argument("--plot", type=Path, default=None, metavar="PNG", help="several roots: draw the rates per bin")
    args = p.parse_args(list(argv))
    labels = args.labels or [str(r) for r in args.roots]
    if len(labels) != len(args.roots) or len(set(labels)) != len(labels):
        p.error("--labels needs one distinct name per root")
    roots = dict(zip(labels, args.roots, strict=True))
    try:
        for metric, title in TABLE_METRICS.items():
            body = (
                table(args.roots[0], args.objects, args.kinds, args.bins, metric)
                if len(roots) == 1
                else comparison_table(roots, args.objects, args.kinds, args.bins, metric)
            )
            print(f"{title}\n\n{body}")
        if len(roots) == 1:
            cells = combined_table(args.roots[0], args.objects, args.kinds, args.bins, CELL_METRICS)
            print(" / ".join(TABLE_METRICS[m] for m in CELL_METRICS) + f"\n\n{cells}")
        for metric, title in TABLE_METRICS.items():
            pooled = summary_table(roots, args.objects, args.kinds, args.bins, metric)
            print(f"{title}, pooled over the occluder kinds\n\n{pooled}")
        if len(roots) > 1:
            print(wins_table(roots, args.objects, args.kinds, args.bins))
            if args.plot is not None:
                print(f"wrote {plot(roots, args.objects, args.kinds, args.bins, args.plot)}")
    except FileNotFoundError as exc:
        print(f"suite_table: missing evaluation {exc.filename}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
