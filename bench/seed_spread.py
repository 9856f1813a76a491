"""Mean and spread over patch-sampling seeds of `patchpose eval` runs: one model, each set at several seeds.

A model's rates on a few hundred renders move by several renders with the patch-sampling seed alone
(`patchpose eval --seed`; docs/benchmark.md, "Every earlier render replayed"), more than some adoption margins,
so adoption is decided on the mean over seeds. Each ``--set NAME=RUN,RUN,...`` names one set's runs (the same
split at different seeds); the table gives, per set and per occlusion bin with instances, 2D < 5 px and
AD{D|I} < 10 % as the mean over the runs with their range, and ``--unoccluded NAME`` adds the fraction of that
set's mean 2D rate kept at 40-60 % (the benchmark issue's target: at least 0.8)::

    python bench/seed_spread.py --set unoccluded=runs/v9_test_s0,runs/v9_test_s1,runs/v9_test_s2 \
        --set occluded=runs/v9_occ_s0,runs/v9_occ_s1,runs/v9_occ_s2 --unoccluded unoccluded
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from training.eval.report import HEADLINE_RATES, METRICS_FILE
from training.metrics import retained

METRICS = HEADLINE_RATES
ALL = "all"
RETAINED_BIN = "40-60 %"
SEED = "seed"


class SeedSpreadError(ValueError):
    """The runs of one set do not describe one split at different seeds."""


@dataclass(frozen=True)
class Spread:
    """``mean`` and range ``lo`` .. ``hi`` of one rate over a set's runs (``None`` where a run has no rate)."""

    mean: float | None
    lo: float | None
    hi: float | None

    @classmethod
    def of(cls, values: Sequence[float | None]) -> Spread:
        known = [float(v) for v in values if v is not None]
        if not known or len(known) < len(values):
            return cls(None, None, None)
        return cls(sum(known) / len(known), min(known), max(known))

    def cell(self) -> str:
        if self.mean is None or self.lo is None or self.hi is None:
            return "-"
        return f"{self.mean:.3f} ({self.lo:.3f}–{self.hi:.3f})"


BinSpreads = dict[str, tuple[int, dict[str, Spread]]]
"""Per bin: the instance count and each metric's :class:`Spread`."""


def bins_of(metrics: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """A metrics file's summaries: ``"all"``, then each occlusion bin that holds instances, in the file's order."""
    overall = metrics["overall"]
    out: dict[str, Mapping[str, Any]] = {ALL: overall["summary"]}
    for name, summary in overall["by_occlusion"].items():
        if summary["n_instances"]:
            out[name] = summary
    return out


def load(run: Path) -> dict[str, Any]:
    """The ``metrics.json`` of the evaluation in ``run``."""
    metrics: dict[str, Any] = json.loads((run / METRICS_FILE).read_text())
    return metrics


def set_spread(runs: Sequence[Mapping[str, Any]]) -> BinSpreads:
    """Per bin of one set's runs: its instance count and each metric's :class:`Spread`.

    Raises :class:`SeedSpreadError` unless the runs are one evaluation at distinct seeds: the same split and
    configuration (limit, patches, estimator; all but the seed) and the same instance count in every bin.
    """
    if not runs:
        raise SeedSpreadError("a set needs at least one run")
    setups = [(m["split"], {k: v for k, v in m["config"].items() if k != SEED}) for m in runs]
    if any(s != setups[0] for s in setups):
        raise SeedSpreadError("the runs differ in split or configuration beyond the seed")
    per_run = [bins_of(m) for m in runs]
    counts = [{b: s["n_instances"] for b, s in bins.items()} for bins in per_run]
    if any(c != counts[0] for c in counts):
        raise SeedSpreadError(f"the runs hold different renders per bin: {counts}")
    seeds = [m["config"][SEED] for m in runs]
    if len(set(seeds)) != len(seeds):
        raise SeedSpreadError(f"the runs repeat a seed: {seeds}")
    return {
        b: (int(n), {k: Spread.of([bins[b][k] for bins in per_run]) for k in METRICS}) for b, n in counts[0].items()
    }


def kept(unoccluded: BinSpreads, occluded: BinSpreads) -> float | None:
    """Mean 2D rate at 40-60 % of ``occluded`` over the mean unoccluded one (``None`` without either, or at 0)."""
    if RETAINED_BIN not in occluded:
        return None
    return retained(occluded[RETAINED_BIN][1]["proj_2d_5px"].mean, unoccluded[ALL][1]["proj_2d_5px"].mean)


def table(sets: Mapping[str, Sequence[Mapping[str, Any]]], unoccluded: str | None = None) -> str:
    """The Markdown table of every set's bins (module docstring), and the 40-60 % retention under it."""
    spreads = {name: set_spread(runs) for name, runs in sets.items()}
    lines = [
        "| set | runs | bin | n | " + " | ".join(f"{t}, mean (range)" for t in METRICS.values()) + " |",
        "|---|---:|---|---:|" + "---:|" * len(METRICS),
    ]
    for name, bins in spreads.items():
        for b, (n, metric) in bins.items():
            cells = " | ".join(metric[k].cell() for k in METRICS)
            lines.append(f"| {name} | {len(sets[name])} | {b} | {n} | {cells} |")
    out = "\n".join(lines) + "\n"
    if unoccluded is not None:
        for name, bins in spreads.items():
            if name != unoccluded and (k := kept(spreads[unoccluded], bins)) is not None:
                out += f"\n{name}: kept at {RETAINED_BIN} of {unoccluded}'s 2D rate, over the seeds' means: {k:.2f}\n"
    return out


def parse_set(text: str) -> tuple[str, list[Path]]:
    """``NAME=RUN,RUN,...`` -> the name and the run directories (``ValueError`` without either)."""
    name, sep, runs = text.partition("=")
    paths = [Path(r) for r in runs.split(",") if r]
    if not sep or not name or not paths:
        raise ValueError(f"expected NAME=RUN,RUN,..., got {text!r}")
    return name, paths


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", dest="sets", action="append", required=True, metavar="NAME=RUN,RUN,...")
    p.add_argument("--unoccluded", default=None, metavar="NAME", help="the set the 40-60 %% retention divides by")
    args = p.parse_args(list(argv))
    try:
        named = dict(parse_set(s) for s in args.sets)
    except ValueError as e:
        p.error(str(e))
    if args.unoccluded is not None and args.unoccluded not in named:
        p.error(f"--unoccluded {args.unoccluded!r} is not one of the sets {list(named)}")
    try:
        print(table({name: [load(r) for r in runs] for name, runs in named.items()}, args.unoccluded), end="")
    except (OSError, SeedSpreadError) as e:
        print(f"seed_spread: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
