"""The BOP results file (:mod:`training.eval.results_csv`): the exact bytes written for known rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.eval.results_csv import RESULTS_FILE, RESULTS_HEADER, ResultRow, write_results_csv


def test_rows_are_written_in_the_bop_results_format(tmp_path: Path) -> None:
    quarter_turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rows = [
        ResultRow(1, 2, 3, 0.123456789, quarter_turn, np.array([1.5, -2.25, 700.0]), 0.0421),
        ResultRow(1, 3, 3, 1.0, np.eye(3), np.zeros(3), -1.0),  # time unknown
    ]
    path = tmp_path / RESULTS_FILE
    write_results_csv(rows, path)
    R_quarter = " ".join(f"{v:.8f}" for v in (0, -1, 0, 1, 0, 0, 0, 0, 1))
    R_identity = " ".join(f"{v:.8f}" for v in (1, 0, 0, 0, 1, 0, 0, 0, 1))
    assert path.read_bytes().decode().split("\r\n") == [
        ",".join(RESULTS_HEADER),
        f"1,2,3,0.123457,{R_quarter},1.500000 -2.250000 700.000000,0.042100",
        f"1,3,3,1.000000,{R_identity},0.000000 0.000000 0.000000,-1",
        "",
    ]
    assert RESULTS_HEADER == ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
