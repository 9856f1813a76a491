"""One PNG of a bench run (matplotlib's Agg canvas, no display), three panels:

1. the model alone: patches/s against batch size, with the rate the numpy roofline would allow
   (roofline GFLOP/s / FLOPs per patch) when the model has counted FLOPs;
2. where a request's time goes: per pipeline and scenario, the mean stage times at the lowest concurrency
   (in-process when it ran), stacked;
3. throughput (requests/s) against concurrency per pipeline and scenario, in-process solid, HTTP dashed.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter, NullLocator

from training.bench.report import HTTP, IN_PROCESS, STAGES, unique
from training.bench.results import BenchResult

DPI = 110


def write_plot(r: BenchResult, path: Path) -> Path:
    """The three panels (module docstring) as a PNG at ``path`` (parents created)."""
    fig = Figure(figsize=(19.0, 5.2), dpi=DPI)
    FigureCanvasAgg(fig)
    ax_model, ax_stages, ax_rps = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.0, 1.35, 1.0]})

    batches = [b.batch for b in r.model.rates]
    ax_model.plot(batches, [b.patches_per_s for b in r.model.rates], "o-", label="median round")
    ax_model.plot(batches, [b.best_patches_per_s for b in r.model.rates], ".:", label="fastest round")
    if r.model.flops_per_patch > 0:
        bound = r.roofline.gflops * 1e9 / r.model.flops_per_patch
        ax_model.axhline(bound, color="k", ls="--", lw=1, label=f"numpy roofline {r.roofline.gflops:.0f} GFLOP/s")
        if r.roofline.onnxruntime_gflops:
            ort = r.roofline.onnxruntime_gflops * 1e9 / r.model.flops_per_patch
            ax_model.axhline(ort, color="grey", ls="-.", lw=1, label="onnxruntime MatMul rate")
    ax_model.set(xscale="log", yscale="log", xlabel="batch (patches per call)", ylabel="patches/s")
    ax_model.set_xticks(batches, [str(b) for b in batches])
    ax_model.xaxis.set_minor_locator(NullLocator())
    ax_model.set_title(f"model {r.model.name} alone ({r.model.threads} threads)")
    ax_model.legend(fontsize=8)

    cmin = min(c.concurrency for c in r.cells)
    transport = IN_PROCESS if any(c.transport == IN_PROCESS for c in r.cells) else HTTP
    base = [c for c in r.cells if c.transport == transport and c.concurrency == cmin]
    labels = [f"{c.pipeline}: {c.scenario}" for c in base]
    colours = colormaps["tab10"]
    left = [0.0] * len(base)
    for i, s in enumerate(STAGES):
        widths = [c.stages_ms.get(f"{s}_ms", 0.0) for c in base]
        ax_stages.barh(labels, widths, left=left, color=colours(i), label=s)
        left = [a + b for a, b in zip(left, widths, strict=True)]
    ax_stages.plot([c.p50_ms or 0.0 for c in base], labels, "k|", ms=14, mew=2, label="client p50")
    ax_stages.invert_yaxis()
    ax_stages.set(xlabel="ms per request (stages summed over objects)")
    ax_stages.set_title(f"where the time goes ({transport}, c={cmin})")
    ax_stages.legend(fontsize=8, loc="lower right")
    ax_stages.tick_params(axis="y", labelsize=8)

    keys = unique(f"{c.pipeline}: {c.scenario}" for c in r.cells)
    for i, key in enumerate(keys):
        for t, ls in ((IN_PROCESS, "-"), (HTTP, "--")):
            pts = sorted(
                (c.concurrency, c.throughput_rps)
                for c in r.cells
                if f"{c.pipeline}: {c.scenario}" == key and c.transport == t
            )
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax_rps.plot(xs, ys, ls, marker="o", color=colours(i % 10), label=key)
    ax_rps.set(xscale="log", yscale="log", xlabel="concurrent clients", ylabel="requests/s")
    ax_rps.set_xticks(
        sorted({c.concurrency for c in r.cells}), [str(c) for c in sorted({c.concurrency for c in r.cells})]
    )
    ax_rps.xaxis.set_minor_locator(NullLocator())
    for axis in (ax_rps.yaxis, ax_model.yaxis):
        axis.set_major_formatter(LogFormatter(labelOnlyBase=False))
        axis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.5)))
    ax_rps.set_title("throughput (in-process solid, HTTP dashed)")
    handles, names = ax_rps.get_legend_handles_labels()
    seen = dict(zip(names, handles, strict=True))
    ax_rps.legend(seen.values(), seen.keys(), fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
