"""The BOP results file ``results.csv``: one row per returned pose.

Columns :data:`RESULTS_HEADER`: ``scene_id,im_id,obj_id,score,R,t,time`` with ``R`` as 9 space-separated
row-major values, ``t`` as 3 space-separated values in mm and ``time`` the wall time in seconds of the estimator
call for that object in that image (``-1`` when unknown).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

RESULTS_FILE = "results.csv"
RESULTS_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


@dataclass(frozen=True)
class ResultRow:
    """One row of the BOP results file."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    time_s: float


def write_results_csv(rows: Sequence[ResultRow], path: Path) -> None:
    """Write ``rows`` in the BOP results format (see the module docstring)."""
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(RESULTS_HEADER)
        for r in rows:
            writer.writerow(
                [
                    r.scene_id,
                    r.im_id,
                    r.obj_id,
                    f"{r.score:.6f}",
                    " ".join(f"{v:.8f}" for v in np.asarray(r.R_m2c).reshape(9)),
                    " ".join(f"{v:.6f}" for v in np.asarray(r.t_m2c).reshape(3)),
                    f"{r.time_s:.6f}" if r.time_s >= 0 else "-1",
                ]
            )
