"""Occlusion bins, the breakdown by them and the accuracy curves per bin (:mod:`training.eval.stats`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.training.eval.tiny_bop import oracle_model, quiet, recording_model, write_tiny_bop
from training.bop import BopDataset
from training.eval.config import EvalConfig
from training.eval.run import evaluate_models
from training.eval.stats import OCCLUSION_BINS


def test_occlusion_breakdown_puts_each_instance_in_one_bin(dataset: BopDataset) -> None:
    ev = evaluate_models(dataset, [oracle_model(dataset, missing={3})], quiet())
    bins = ev.metrics["objects"]["fixture"]["by_occlusion"]
    assert list(bins) == [b.name for b in OCCLUSION_BINS]
    assert sum(b["n_instances"] for b in bins.values()) == 4
    assert bins["0 %"]["n_instances"] == 2
    assert bins["0 %"]["proj_2d_5px"] == pytest.approx(1.0)
    occluded = [name for name, b in bins.items() if name != "0 %" and b["n_instances"]]
    assert len(occluded) == 2  # visib ~0.7 and ~0.45 fall in two different bins
    assert bins["80-100 %"]["n_instances"] == 0
    assert bins["80-100 %"]["proj_2d_5px"] is None


@pytest.mark.parametrize(
    ("visib_fract", "name"),
    [(1.0, "0 %"), (0.99, "0 %"), (0.989, "0-20 %"), (0.8, "0-20 %"), (0.79, "20-40 %"), (0.6, "20-40 %"),
     (0.5, "40-60 %"), (0.2, "60-80 %"), (0.19, "80-100 %"), (0.0, "80-100 %")],
)  # fmt: skip
def test_occlusion_bins_cover_visibility_without_overlap(visib_fract: float, name: str) -> None:
    assert [b.name for b in OCCLUSION_BINS if b.contains(visib_fract)] == [name]


def test_curves_per_occlusion_bin(tmp_path: Path) -> None:
    ds: BopDataset = write_tiny_bop(tmp_path / "bop")
    model, _ = recording_model(tmp_path)
    ev = evaluate_models(ds, [model], EvalConfig(num_patches=16, gt_region=True, progress=False))
    by_occ = ev.curves["by_occlusion"]
    assert list(by_occ["overall"]) == [b.name for b in OCCLUSION_BINS]
    counts = {name: (c or {}).get("n_instances", 0) for name, c in by_occ["overall"].items()}
    expected = {b.name: sum(b.contains(r.visib_fract) for r in ev.results) for b in OCCLUSION_BINS}
    assert counts == expected
    assert counts["0 %"] == 2
    assert ev.curves["overall"]["n_instances"] == 4
    assert by_occ["objects"]["fixture"] == by_occ["overall"]
    assert any(c is None for c in by_occ["overall"].values())
