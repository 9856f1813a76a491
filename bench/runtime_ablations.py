"""Run-time ablations of the patch estimator (no retraining): the paper's supplementary section 1.3 / Fig. 2.

(a) ``patches``: the number of patches sampled per region, uniformly in the region as the service does
    (:func:`service.sampling.random_centres`): ``--patches`` (default 1 16 32 64 128 512).
(b) ``sampling``: uniform in the ground-truth region versus the oracle inside the ground-truth visible mask
    (:func:`service.sampling.mask_centres`, ``EvalConfig.sampling = "mask"``), at each of ``--mask-patches``.
    Both arms use the ground-truth region, so only where the patches lie differs.

Each setting is one :func:`training.eval.run.evaluate_models` run over the frames of ``--split`` (all given
splits pooled), with the same per-frame seeds. ``--region gt`` (the default) also gives (a) the
ground-truth region, isolating the pose stage and sparing the detection pass; ``--region detect`` runs
(a) with detection in the loop, as ``patchpose eval`` does.

Writes into ``--out``: ``ablations.json`` (every setting's pooled summary, per-object summaries, occlusion
breakdown and curves), ``ablations.md`` (a Markdown table) and ``ablations.png`` (accuracy against the
number of patches). Example::

    python bench/runtime_ablations.py --dataset data/suite_v1/box --split test_shapes_40-60 \\
        --models models --objects box --out runs/ablations/box_shapes_40-60
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from service.pipeline.config import PAPER
from training import metrics
from training.bop import BopDataset
from training.eval.config import EvalConfig
from training.eval.errors import EvaluationError
from training.eval.estimators import EvalModel, load_models
from training.eval.run import evaluate_models
from training.eval.scoring import InstanceResult
from training.eval.stats import breakdown, curves, summarise
from training.plots import figure, save

DEFAULT_PATCHES = (1, 16, 32, 64, 128, 512)
JSON_FILE = "ablations.json"
TABLE_FILE = "ablations.md"
PLOT_FILE = "ablations.png"


@dataclass(frozen=True)
class Setting:
    """One evaluation of an ablation: ``num_patches`` centres, ``sampling`` rule, ground-truth region or not."""

    ablation: str
    num_patches: int
    sampling: Literal["uniform", "mask"]
    gt_region: bool

    @property
    def key(self) -> tuple[int, str, bool]:
        """What determines the evaluation (settings of both ablations with one key are evaluated once)."""
        return self.num_patches, self.sampling, self.gt_region


def settings(patches: Sequence[int], mask_patches: Sequence[int], region: str) -> list[Setting]:
    """The settings of ablations (a) then (b); see the module docstring."""
    a = [Setting("patches", n, "uniform", region == "gt") for n in patches]
    b = [Setting("sampling", n, sampling, True) for n in mask_patches for sampling in ("uniform", "mask")]
    return a + b


def run_setting(
    datasets: Sequence[BopDataset], models: Sequence[EvalModel], base: EvalConfig, s: Setting
) -> list[InstanceResult]:
    """Instance results of ``models`` on every dataset under setting ``s``."""
    config = replace(base, num_patches=s.num_patches, sampling=s.sampling, gt_region=s.gt_region)
    results: list[InstanceResult] = []
    for ds in datasets:
        results += evaluate_models(ds, models, replace(config, split=ds.split)).results
    return results


def report(s: Setting, results: Sequence[InstanceResult], seconds: float) -> dict[str, Any]:
    """One setting's entry of ``ablations.json``."""
    return {
        "ablation": s.ablation,
        "num_patches": s.num_patches,
        "sampling": s.sampling,
        "gt_region": s.gt_region,
        "seconds": seconds,
        "summary": summarise(results),
        "objects": {
            name: summarise([r for r in results if r.model == name]) for name in sorted({r.model for r in results})
        },
        "by_occlusion": breakdown(results),
        "curves": curves(results),
    }


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(runs: Sequence[dict[str, Any]]) -> str:
    """A Markdown table, one row per setting: rates, AUC, median 2D error and the estimator call's p50 time."""
    head = "| ablation | sampling | region | patches | n | 2D < 5 px | AD{D\\|I} < 10 % | AUC ADD-S | median 2D px "
    head += "| p50 ms |"
    lines = [head, "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        s = r["summary"]
        errors = s["errors"] or {}
        median_2d = (errors.get("proj_2d_px") or {}).get("median")
        total = (s["timing_ms"] or {}).get("total") or {}
        lines.append(
            f"| {r['ablation']} | {r['sampling']} | {'gt' if r['gt_region'] else 'detect'} | {r['num_patches']} | "
            f"{s['n_instances']} | {_fmt(s['proj_2d_5px'])} | {_fmt(s['add_adi_10pct'])} | {_fmt(s['auc_adds_10cm'])} "
            f"| {_fmt(median_2d, 1)} | {_fmt(total.get('p50'), 1)} |"
        )
    return "\n".join(lines) + "\n"


def plot_runs(runs: Sequence[dict[str, Any]], out_png: Path) -> Path:
    """Two panels against the number of patches (log scale): (a) 2D < 5 px and AD{D|I} < 10 % with uniform
    sampling; (b) 2D < 5 px, uniform versus mask sampling."""
    fig, axes = figure(1, 2)
    panels = (
        ("patches", [("uniform", "proj_2d_5px", "2D < 5 px"), ("uniform", "add_adi_10pct", "AD{D|I} < 10 %")]),
        (
            "sampling",
            [("uniform", "proj_2d_5px", "uniform in region"), ("mask", "proj_2d_5px", "on the mask (oracle)")],
        ),
    )
    for ax, (ablation, lines) in zip(axes[0], panels, strict=True):
        for sampling, key, label in lines:
            pts = sorted(
                (r["num_patches"], r["summary"][key])
                for r in runs
                if r["ablation"] == ablation and r["sampling"] == sampling and r["summary"][key] is not None
            )
            if pts:
                x, y = np.asarray(pts, dtype=np.float64).T
                ax.plot(x, y, marker="o", label=label)
        ax.set_xscale("log", base=2)
        ax.set_ylim(0.0, 1.0)
        ax.set_xlabel("patches per region")
        ax.set_ylabel("fraction of instances")
        ax.set_title(f"({'a' if ablation == 'patches' else 'b'}) {ablation}")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="lower right")
    return save(fig, out_png)


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True, help="BOP dataset root (e.g. data/suite_v1/box)")
    p.add_argument("--split", nargs="+", default=["test"], help="split folder(s), pooled")
    p.add_argument("--models", type=Path, required=True, help="directory of models/<name>/model.onnx")
    p.add_argument("--objects", nargs="+", default=[], metavar="NAME", help="model names (default: all)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--patches", type=int, nargs="+", default=list(DEFAULT_PATCHES), help="ablation (a)")
    p.add_argument("--mask-patches", type=int, nargs="*", default=list(DEFAULT_PATCHES), help="ablation (b)")
    p.add_argument("--region", choices=("gt", "detect"), default="gt", help="region of ablation (a)")
    p.add_argument("--limit", type=int, default=None, help="at most N frames per object and split")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--progress", action="store_true", help="a progress bar per evaluation")
    return p.parse_args(list(argv))


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    if any(n < 1 for n in [*args.patches, *args.mask_patches]):
        print("runtime_ablations: patch counts must be >= 1", file=sys.stderr)
        return 2
    try:
        models = load_models(args.models, args.objects, PAPER)
        datasets = [BopDataset(args.dataset, split) for split in args.split]
        base = EvalConfig(objects=tuple(args.objects), seed=args.seed, limit=args.limit, progress=args.progress)
        done: dict[tuple[int, str, bool], tuple[list[InstanceResult], float]] = {}
        runs = []
        for s in settings(args.patches, args.mask_patches, args.region):
            if s.key not in done:
                start = time.perf_counter()
                results = run_setting(datasets, models, base, s)
                done[s.key] = (results, time.perf_counter() - start)
            runs.append(report(s, *done[s.key]))
            px5 = runs[-1]["summary"]["proj_2d_5px"]
            print(f"{s.ablation:>8} {s.sampling:>7} {s.num_patches:>4} patches: 2D-5px {px5}")
    except EvaluationError as exc:
        print(f"runtime_ablations: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    content = {
        "dataset": str(args.dataset),
        "splits": list(args.split),
        "models": str(args.models),
        "objects": [m.meta.name for m in models],
        "limit": args.limit,
        "seed": args.seed,
        "region": args.region,
        "thresholds": {"proj_2d_px": metrics.PROJ_2D_THRESHOLD_PX, "add_adi_diameter": metrics.ADD_THRESHOLD_DIAMETER},
        "command": shlex.join(["python", "bench/runtime_ablations.py", *argv]),
        "runs": runs,
    }
    (out / JSON_FILE).write_text(json.dumps(content, indent=2, allow_nan=False) + "\n")
    (out / TABLE_FILE).write_text(markdown_table(runs))
    plot_runs(runs, out / PLOT_FILE)
    print(f"wrote {out / JSON_FILE}, {out / TABLE_FILE}, {out / PLOT_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
