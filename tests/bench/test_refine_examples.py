"""bench/refine_examples.py: the before/after figure from two results.csv of the same renders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tests.bench.scripts import load_script
from tests.training.eval.tiny_bop import OBJ_ID, write_tiny_bop
from training.eval.results_csv import RESULTS_FILE, ResultRow, write_results_csv


def test_the_figure_has_a_tile_per_frame_and_a_row_per_pair(tmp_path: Path) -> None:
    bench = load_script("refine_examples")
    dataset = write_tiny_bop(tmp_path / "data" / "tiny_test")
    for name, factor in (("before", 1.06), ("after", 1.0)):
        rows = [
            ResultRow(f.scene_id, f.im_id, OBJ_ID, 0.5, f.instances[0].R_m2c, factor * f.instances[0].t_m2c, 0.01)
            for f in dataset.frames()
        ]
        (tmp_path / name).mkdir()
        write_results_csv(rows, tmp_path / name / RESULTS_FILE)
    pair = f"tiny:{OBJ_ID}:{tmp_path / 'before'}:{tmp_path / 'after'}"
    out = tmp_path / "fig.png"
    argv = ["--pair", pair, "--pair", pair, "--datasets", str(tmp_path / "data"), "--frames", "2", "--out", str(out)]
    assert bench.main(argv) == 0
    image = cv2.imread(str(out))
    side = bench.ZOOM * bench.CROP_PX
    assert image.shape == (2 * side, 2 * side, 3)
    for rgb in (bench.COLOURS_RGB[0], bench.COLOURS_RGB[2]):  # "before" and the truth ("after" is under the truth)
        assert (image == np.array(rgb[::-1])).all(axis=-1).any()
    assert bench.main([*argv[:-4], "--frames", "9", "--out", str(out)]) == 2  # more frames than the runs have
