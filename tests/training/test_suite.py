"""``patchpose suite``: a tiny suite reads back through BopDataset, stays in its bins, and repeats byte for byte."""

from __future__ import annotations

import hashlib
import json
import shlex
from pathlib import Path

import pytest

from service.cli import main as cli_main
from training.bop import BopDataset
from training.eval.stats import OCCLUSION_BINS
from training.suite import (
    KINDS,
    MANIFEST_FILE,
    RESERVED_SEEDS,
    SUITE_BINS,
    SuiteError,
    main,
    occlusion_range,
    plan,
    split_seed,
)

TINY = ["--objects", "duck", "--bins", "0", "40-60", "--images-per-bin", "2"]
SMALL = ["--scale", "0.25", "--distance", "300-450", "--workers", "1", "--quiet"]


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_tiny_suite_reads_back_in_its_bins_and_repeats(tmp_path: Path) -> None:
    argv = [*TINY, "--out", str(tmp_path / "a"), *SMALL]
    assert cli_main(["suite", *argv]) == 0
    m = json.loads((tmp_path / "a" / MANIFEST_FILE).read_text())
    assert m["version"] == 1
    assert list(m["objects"]) == ["duck"]
    assert m["objects"]["duck"]["obj_id"] == 2
    assert list(m["kinds"]) == ["shapes", "objects"]
    assert list(m["bins"]) == ["0", "40-60"]
    assert m["seeds"] == {"duck": {"shapes": {"0": 50200, "40-60": 50203}, "objects": {"0": 50210, "40-60": 50213}}}
    assert m["counts"] == {"duck": {k: {"0": 2, "40-60": 2} for k in ("shapes", "objects")}}
    assert m["pool"] == "test"
    assert shlex.split(m["command"])[:2] == ["patchpose", "suite"]
    assert "--images-per-bin 2" in m["command"]
    assert [s["split"] for s in m["splits"]] == [
        "test_shapes_0",
        "test_shapes_40-60",
        "test_objects_0",
        "test_objects_40-60",
    ]
    for s in m["splits"]:
        ds = BopDataset(tmp_path / "a" / s["root"], s["split"])
        frames = ds.frames()
        assert len(frames) == 2
        assert ds.models_info[2].diameter_mm > 0
        b = SUITE_BINS[s["bin"]]
        visib = [f.instances[0].visib_fract for f in frames]
        assert all(b.contains(v) for v in visib)
        assert min(visib) == pytest.approx(s["visib_fract"]["min"])
        assert ds.rgb(frames[0]).shape == (120, 160, 3)
        assert f"--seed {s['seed']}" in s["synth_command"]
        assert "--pool test" in s["synth_command"]
        assert f"--occluders {s['kind']}" in s["synth_command"]
    assert all(v == 1.0 for s in m["splits"] if s["bin"] == "0" for v in s["visib_fract"].values())

    assert main([*argv]) == 2  # a suite is already there
    assert main([*TINY, "--out", str(tmp_path / "b"), *SMALL]) == 0
    assert _digest(tmp_path / "a" / "duck") == _digest(tmp_path / "b" / "duck")


def test_depth_adds_depth_images_and_changes_no_other_file(tmp_path: Path) -> None:
    one = ["--objects", "duck", "--kinds", "objects", "--bins", "40-60", "--images-per-bin", "2", *SMALL]
    assert main([*one, "--out", str(tmp_path / "plain")]) == 0
    assert main([*one, "--out", str(tmp_path / "deep"), "--depth"]) == 0
    plain, deep = _digest(tmp_path / "plain" / "duck"), _digest(tmp_path / "deep" / "duck")
    depth_files = {k for k in deep if "/depth/" in k}
    assert len(depth_files) == 2
    assert {k: v for k, v in deep.items() if k not in depth_files} == plain
    m = json.loads((tmp_path / "deep" / MANIFEST_FILE).read_text())
    assert m["scene"]["depth"] is True
    assert "--depth" in shlex.split(m["command"])
    assert "--depth" in shlex.split(m["splits"][0]["synth_command"])
    ds = BopDataset(tmp_path / "deep" / "duck", "test_objects_40-60")
    depth = ds.depth_mm(ds.frames()[0])
    assert depth.shape == (120, 160)
    assert 0.0 < depth[depth > 0].min() < 450.0  # the object 300-450 mm away, occluders in front of it


def test_bad_arguments_are_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--objects", "teapot", "--out", str(tmp_path)]) == 2
    assert main(["--bins", "80-100", "--out", str(tmp_path)]) == 2
    assert main(["--kinds", "shapes", "shapes", "--out", str(tmp_path)]) == 2
    assert main(["--images-per-bin", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "teapot" in err
    assert "repeated" in err
    assert not any(tmp_path.iterdir())


def test_seeds_are_fixed_unique_and_never_training_seeds() -> None:
    splits = plan(["box", "duck", "can"], list(KINDS), list(SUITE_BINS), 100)
    seeds = [s.seed for s in splits]
    assert len(splits) == 3 * 2 * 5
    assert len(set(seeds)) == len(seeds)
    assert not set(seeds) & RESERVED_SEEDS
    assert split_seed("box", "shapes", "20-40") == 50_102
    assert split_seed("can", "objects", "60-80") == 50_314
    assert split_seed("box", "shapes", "20-40", version=2) == 60_102
    assert {s.split for s in splits if s.obj == "box"} == {f"test_{k}_{b}" for k in KINDS for b in SUITE_BINS}
    with pytest.raises(SuiteError):
        plan(["box"], ["shapes"], [], 1)


def test_occlusion_ranges_fall_inside_their_bins() -> None:
    assert [b.name for b in SUITE_BINS.values()] == [b.name for b in OCCLUSION_BINS[:5]]
    assert occlusion_range(SUITE_BINS["0"]) == (0.0, 0.0)
    for name, b in SUITE_BINS.items():
        lo, hi = occlusion_range(b)
        assert 0.0 <= lo <= hi < 1.0
        assert b.contains(1.0 - lo), name
        assert b.contains(1.0 - hi), name
    assert occlusion_range(SUITE_BINS["20-40"]) == pytest.approx((0.2, 0.4), abs=1e-5)
