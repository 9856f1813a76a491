"""``bench/distances.py``: its bands are synth's distances, its rows count detections, rates and distance errors."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tests.bench.scripts import load_script
from tests.bench.test_cameras import INF, result
from training import synth


def test_every_band_is_a_synth_distance_range() -> None:
    bench = load_script("distances")
    for distance in bench.BANDS.values():
        args = synth.build_parser().parse_args(
            ["--mesh", "box", "--out", "x", "--num-images", "1", "--distance", distance]
        )
        assert args.distance == tuple(float(v) for v in distance.split("-"))
    default = synth.build_parser().parse_args(["--mesh", "box", "--out", "x", "--num-images", "1"]).distance
    trained = bench.BANDS["trained 600-1000 mm"]
    assert default == tuple(float(v) for v in trained.split("-"))  # the trained band is the training renders' range


def test_a_row_counts_detections_rates_and_the_median_distance_error() -> None:
    bench = load_script("distances")
    truth = SimpleNamespace(
        frames=lambda: [
            SimpleNamespace(scene_id=0, im_id=i, instances=[SimpleNamespace(obj_id=1, t_m2c=np.array([0, 0, 500.0]))])
            for i in range(3)
        ]
    )
    results = [result(0, 4.0, 5.0, 505.0), result(1, 8.0, 20.0, 490.0), result(2, INF, INF, None)]
    row = bench.summarise("near 450-550 mm", (1.0, 0.5), results, truth)
    assert (row.n, row.detected, row.proj_2d, row.add_adi) == (
        3, pytest.approx(2 / 3), pytest.approx(1 / 3), pytest.approx(1 / 3)
    )  # fmt: skip
    assert row.median_distance == pytest.approx(-0.005)
    lines = bench.table({"box": [row]}).splitlines()
    assert lines[2] == "| box | near 450-550 mm | 1, 0.5 | 3 | 0.67 | 0.33 | 0.33 | -0.5 % | 0.50 |"


def test_an_unknown_band_or_pyramid_is_refused(tmp_path: Path) -> None:
    bench = load_script("distances")
    base = ["--models", "m", "--objects", "box", "--data", str(tmp_path)]
    with pytest.raises(SystemExit):
        bench.main([*base, "--bands", "very far"])
    with pytest.raises(SystemExit):
        bench.main([*base, "--pyramids", "1,x"])
