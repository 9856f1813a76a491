"""Markdown tables of `patchpose eval` runs over the occlusion suite: one row per object and occluder kind.

Reads ``ROOT/<object>/<kind>_<bin>/metrics.json`` (the layout of the loop in ``docs/benchmark.md``) and prints,
per metric (2D < 5 px, AD{D|I} < 10 %), the rate per occlusion bin and the fraction of the unoccluded rate kept
at 40-60 % (the benchmark issue's target: at least 0.8)::

    python bench/suite_table.py runs/suite_preview_v3 --objects box duck can
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from training.evaluate import METRICS_FILE
from training.suite import KINDS, SUITE_BINS

METRICS = {"proj_2d_5px": "2D < 5 px", "add_adi_10pct": "AD{D|I} < 10 %"}
RETAINED_BIN = "40-60"


def rate(root: Path, obj: str, kind: str, bin_name: str, metric: str) -> float | None:
    """``metric`` of the evaluation ``root/obj/kind_bin`` (``None`` when it has no instance)."""
    path = root / obj / f"{kind}_{bin_name}" / METRICS_FILE
    value: float | None = json.loads(path.read_text())["overall"]["summary"][metric]
    return value


def retained(rates: dict[str, float | None]) -> float | None:
    """The 40-60 % rate over the unoccluded one (``None`` when either is missing or the unoccluded is 0)."""
    base, occ = rates.get("0"), rates.get(RETAINED_BIN)
    return None if base is None or occ is None or base == 0 else occ / base


def table(root: Path, objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str], metric: str) -> str:
    """One Markdown table of ``metric``: rows object x kind, columns the bins and the 40-60 % retention."""
    head = "| object | occluders | " + " | ".join(f"{b} %" for b in bins) + " | kept at 40-60 % |"
    lines = [head, "|---|---|" + "---:|" * (len(bins) + 1)]
    for obj in objects:
        for kind in kinds:
            rates = {b: rate(root, obj, kind, b, metric) for b in bins}
            cells = ["-" if v is None else f"{v:.2f}" for v in rates.values()]
            kept = retained(rates)
            lines.append(f"| {obj} | {kind} | " + " | ".join(cells) + f" | {'-' if kept is None else f'{kept:.2f}'} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path, help="ROOT/<object>/<kind>_<bin>/metrics.json")
    p.add_argument("--objects", nargs="+", required=True)
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    p.add_argument("--bins", nargs="+", default=list(SUITE_BINS), choices=list(SUITE_BINS))
    args = p.parse_args(list(argv))
    try:
        for metric, title in METRICS.items():
            print(f"{title}\n\n{table(args.root, args.objects, args.kinds, args.bins, metric)}")
    except FileNotFoundError as exc:
        print(f"suite_table: missing evaluation {exc.filename}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
