"""The BOP results file ``results.csv``: one row per returned pose, as the BOP toolkit reads and evaluates it.

Columns :data:`RESULTS_HEADER`: ``scene_id,im_id,obj_id,score,R,t,time`` (``inout.load_bop_results``, version
``bop19``) with ``R`` as 9 space-separated row-major values of ``R_m2c``, ``t`` as 3 space-separated values of
``t_m2c`` in mm and ``time`` the run time in seconds of the whole image: the same value on every row of one image
(the toolkit's ``check_consistent_timings`` refuses two times more than :data:`TIME_TOLERANCE_S` apart), ``-1``
when unknown. Lines end with ``\\n``.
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
TIME_TOLERANCE_S = 0.001
"""How far apart the toolkit lets the times of one image's rows be."""


@dataclass(frozen=True)
class ResultRow:
    """One row of the BOP results file: a pose ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm of ``obj_id`` in an image,
    its ``score`` and the image's run time ``time_s`` (s, negative when unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    time_s: float


def check_consistent_timings(rows: Sequence[ResultRow]) -> tuple[bool, str]:
    """The BOP toolkit's rule (``inout.check_consistent_timings``): every row of one ``(scene_id, im_id)`` carries
    the time of its first row within :data:`TIME_TOLERANCE_S`. Returns ``(True, "OK")`` or ``(False, why)``."""
    times: dict[tuple[int, int], float] = {}
    for r in rows:
        key = (r.scene_id, r.im_id)
        if key not in times:
            times[key] = r.time_s
        elif abs(times[key] - r.time_s) > TIME_TOLERANCE_S:
            return False, f"the running time for scene {r.scene_id} and image {r.im_id} is not the same for all rows"
    return True, "OK"


def write_results_csv(rows: Sequence[ResultRow], path: Path) -> None:
    """Write ``rows`` in the BOP results format (see the module docstring).

    Raises:
        ValueError: when the rows of one image carry different times (the toolkit would refuse the file).
    """
    ok, why = check_consistent_timings(rows)
    if not ok:
        raise ValueError(why)
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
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


def read_results_csv(path: Path) -> list[ResultRow]:
    """The rows of a BOP results file, read as the toolkit reads them: a first line holding the header is
    skipped, every other line has 7 comma-separated fields, ``R`` 9 row-major values, ``t`` 3 (mm).

    Raises:
        ValueError: a line without 7 fields, or an ``R`` / ``t`` of the wrong length.
    """
    header = ",".join(RESULTS_HEADER)
    rows = []
    with Path(path).open() as f:
        for n, line in enumerate(f):
            if n == 0 and header in line:
                continue
            fields = line.split(",")
            if len(fields) != len(RESULTS_HEADER):
                raise ValueError(f"{path}: line {n + 1} does not have 7 comma-separated fields: {line!r}")
            R = np.array(fields[4].split(), dtype=np.float64)
            t = np.array(fields[5].split(), dtype=np.float64)
            if R.size != 9 or t.size != 3:
                raise ValueError(f"{path}: line {n + 1} needs 9 values of R and 3 of t")
            scene_id, im_id, obj_id = (int(v) for v in fields[:3])
            rows.append(ResultRow(scene_id, im_id, obj_id, float(fields[3]), R.reshape(3, 3), t, float(fields[6])))
    return rows
