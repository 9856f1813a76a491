"""The pose stage's beyond-the-paper rules, measured on the occlusion suite (benchmark issue, "Beyond the paper").

Each *variant* is the paper's single pass (:data:`service.pipeline.config.PAPER`) with some run-time rules changed
(no retraining):

* ``mean`` (the paper), ``median``, ``trimmed``, ``geometric``, ``proximity``: the heatmap aggregation rule
  (:data:`training.research.aggregation.AGGREGATIONS`);
* ``multi``: the pose from each corner's best local maxima (:class:`training.research.hypotheses.MultiHypotheses`);
* ``guided``: half the patches uniform, half where the first half found the object
  (:class:`training.research.sampling.GuidedSampler`);
* ``rescale``: the calibrated rescaled pass (``PipelineConfig.rescale``, :mod:`service.pipeline.rescale`);
* ``weighted``: the rescaled pass with the corners weighted by the model's calibrated corner noise
  (``PipelineConfig.weighted_pnp``, :mod:`service.corner_noise`).

Every variant runs :func:`training.eval.run.evaluate_models` on the same frames with the same per-frame seeds,
on every given split of a suite object (``patchpose suite``: ``test_<kind>_<bin>``), with the ground-truth region
by default (isolating the pose stage; ``--region detect`` puts detection in the loop). Writes into ``--out``:
``rules.json`` (per variant and split: the summary, per-bin breakdown and calibration), ``rules.md`` (2D < 5 px
and AD{D|I} < 10 % per variant and occlusion bin, the two occluder kinds pooled) and ``calibration_<variant>.png``
(the pose score's calibration, :func:`training.plots.plot_calibration`). Example::

    python bench/inference_rules.py --suite data/suite_preview --objects box duck can \\
        --variants mean median trimmed multi guided --out runs/rules_preview
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from service.pipeline.config import PAPER, PipelineConfig
from training.bop import BopDataset, BopFormatError
from training.eval.calibration import calibration
from training.eval.config import EvalConfig
from training.eval.errors import EvaluationError
from training.eval.estimators import load_models
from training.eval.run import evaluate_models
from training.eval.scoring import InstanceResult
from training.eval.stats import breakdown, summarise
from training.plots import plot_calibration
from training.research.rules import ResearchRules
from training.suite import KINDS, SUITE_BINS

JSON_FILE = "rules.json"
TABLE_FILE = "rules.md"
CALIBRATION_FILE = "calibration_{variant}.png"

VARIANTS: Mapping[str, tuple[Mapping[str, Any], Mapping[str, Any]]] = {
    "mean": ({}, {}),
    "median": ({}, {"aggregation": "median"}),
    "trimmed": ({}, {"aggregation": "trimmed"}),
    "geometric": ({}, {"aggregation": "geometric"}),
    "proximity": ({}, {"aggregation": "proximity"}),
    "multi": ({}, {"pose_rule": "multi"}),
    "guided": ({}, {"sampling": "guided"}),
    "rescale": ({"rescale": True}, {}),
    "weighted": ({"rescale": True, "weighted_pnp": True}, {}),
}
"""Variant name -> the :class:`PipelineConfig` and :class:`ResearchRules` fields it changes (``mean``: the paper's
single pass)."""


def variant_config(variant: str) -> tuple[PipelineConfig, ResearchRules]:
    """The pipeline and the research rules of ``variant`` (a key of :data:`VARIANTS`)."""
    if variant not in VARIANTS:
        raise KeyError(f"unknown variant {variant!r}; known: {sorted(VARIANTS)}")
    pipeline, rules = VARIANTS[variant]
    return replace(PAPER, **pipeline), ResearchRules(**rules)


def split_names(kinds: Sequence[str], bins: Sequence[str]) -> list[str]:
    """The suite's split folders ``test_<kind>_<bin>``."""
    return [f"test_{k}_{b}" for k in kinds for b in bins]


def run_variant(
    suite: Path, objects: Sequence[str], splits: Sequence[str], models_dir: Path, variant: str, base: EvalConfig
) -> dict[str, list[InstanceResult]]:
    """Instance results of ``variant`` per split, all objects pooled (each object on its own suite folder)."""
    pipeline, rules = variant_config(variant)
    config = replace(base, pipeline=pipeline, rules=rules)
    models = load_models(models_dir, list(objects), pipeline, None, rules.components())
    out: dict[str, list[InstanceResult]] = {s: [] for s in splits}
    for model in models:
        for split in splits:
            ds = BopDataset(suite / model.meta.name, split)
            out[split] += evaluate_models(ds, [model], replace(config, split=split, objects=(model.meta.name,))).results
    return out


def bin_of(split: str) -> str:
    """The occlusion bin name of a suite split ``test_<kind>_<bin>``."""
    return split.rsplit("_", 1)[1]


def report(per_split: Mapping[str, Sequence[InstanceResult]]) -> dict[str, Any]:
    """One variant's entry: per split and per bin (kinds pooled) the summary, plus overall breakdown/calibration."""
    pooled = [r for rs in per_split.values() for r in rs]
    by_bin: dict[str, list[InstanceResult]] = {}
    for split, rs in per_split.items():
        by_bin.setdefault(bin_of(split), []).extend(rs)
    return {
        "splits": {s: summarise(rs) for s, rs in per_split.items()},
        "bins": {b: summarise(rs) for b, rs in by_bin.items()},
        "objects": {
            name: {b: summarise([r for r in rs if r.model == name]) for b, rs in by_bin.items()}
            for name in sorted({r.model for r in pooled})
        },
        "by_occlusion": breakdown(pooled),
        "calibration": calibration(pooled),
        "calibration_objects": {
            name: calibration([r for r in pooled if r.model == name]) for name in sorted({r.model for r in pooled})
        },
    }


def plot_variant_calibration(run: Mapping[str, Any], out_png: Path) -> Path | None:
    """:func:`training.plots.plot_calibration` of one variant: all objects pooled, then each object with poses."""
    objects = {n: {"calibration": c} for n, c in run["calibration_objects"].items() if c is not None}
    if run["calibration"] is None:
        return None
    metrics = {"overall": {"calibration": run["calibration"]}, "objects": objects}
    return plot_calibration(metrics, out_png, [None, *sorted(objects)])


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def markdown_table(runs: Mapping[str, Mapping[str, Any]], bins: Sequence[str]) -> str:
    """Rows: variant x object (and all objects); columns: ``2D / AD{D|I}`` per bin."""
    lines = [
        "| variant | object | " + " | ".join(f"{b} %" if b != "0" else "0 %" for b in bins) + " |",
        "|---|---|" + "---:|" * len(bins),
    ]
    for variant, r in runs.items():
        rows = [("all", r["bins"]), *r["objects"].items()]
        for name, per_bin in rows:
            cells = [
                f"{_fmt(per_bin[b]['proj_2d_5px'])} / {_fmt(per_bin[b]['add_adi_10pct'])}" if b in per_bin else "-"
                for b in bins
            ]
            lines.append(f"| {variant} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", type=Path, required=True, help="a `patchpose suite` output folder")
    p.add_argument("--objects", nargs="+", required=True, metavar="NAME", help="suite objects = model names")
    p.add_argument("--models", type=Path, default=Path("models"), help="directory of models/<name>/model.onnx")
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    p.add_argument("--bins", nargs="+", default=list(SUITE_BINS), choices=list(SUITE_BINS))
    p.add_argument("--variants", nargs="+", default=["mean", "median", "trimmed", "multi", "guided"], choices=VARIANTS)
    p.add_argument("--region", choices=("gt", "detect"), default="gt")
    p.add_argument("--num-patches", type=int, default=64)
    p.add_argument("--limit", type=int, default=None, help="at most N frames per object and split")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    return p.parse_args(list(argv))


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    splits = split_names(args.kinds, args.bins)
    base = EvalConfig(
        num_patches=args.num_patches,
        seed=args.seed,
        limit=args.limit,
        gt_region=args.region == "gt",
        progress=False,
    )
    runs: dict[str, dict[str, Any]] = {}
    try:
        for variant in args.variants:
            runs[variant] = report(run_variant(args.suite, args.objects, splits, args.models, variant, base))
            cells = ", ".join(f"{b}: {_fmt(s['proj_2d_5px'])}" for b, s in runs[variant]["bins"].items())
            print(f"{variant:>9}  2D-5px  {cells}", flush=True)
    except (EvaluationError, BopFormatError) as exc:
        print(f"inference_rules: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    content = {
        "suite": str(args.suite),
        "objects": list(args.objects),
        "splits": splits,
        "region": args.region,
        "num_patches": args.num_patches,
        "limit": args.limit,
        "seed": args.seed,
        "variants": {v: {"pipeline": dict(VARIANTS[v][0]), "research": dict(VARIANTS[v][1])} for v in args.variants},
        "command": shlex.join(["python", "bench/inference_rules.py", *argv]),
        "runs": runs,
    }
    (args.out / JSON_FILE).write_text(json.dumps(content, indent=2, allow_nan=False) + "\n")
    (args.out / TABLE_FILE).write_text(markdown_table(runs, args.bins))
    for variant, run in runs.items():
        plot_variant_calibration(run, args.out / CALIBRATION_FILE.format(variant=variant))
    print(f"wrote {args.out / JSON_FILE}, {args.out / TABLE_FILE} and the calibration plots")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
