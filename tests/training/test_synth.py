"""``patchpose synth`` end to end: BOP output reads back, same seed -> same bytes for any worker count."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
import pytest

from service.cli import main as cli_main
from training.bop import BopDataset
from training.mesh import load_mesh
from training.synth import main, parse_range, symmetries_from_flag

SMALL = [
    "--width",
    "160",
    "--height",
    "120",
    "--fx",
    "143",
    "--fy",
    "143",
    "--cx",
    "80",
    "--cy",
    "60",
    "--distance",
    "300-450",
    "--quiet",
]


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
def test_same_seed_same_bytes_for_any_worker_count(tmp_path: Path) -> None:
    args = ["--mesh", "box", "--num-images", "6", "--occlusion", "0.1-0.5", "--images-per-scene", "4", *SMALL]
    assert main([*args, "--seed", "7", "--out", str(tmp_path / "a"), "--workers", "1"]) == 0
    assert main([*args, "--seed", "7", "--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert len(a) > 6 * 3
    assert a == b
    assert main([*args, "--seed", "8", "--out", str(tmp_path / "c"), "--workers", "1"]) == 0
    assert _digest(tmp_path / "c") != a  # another seed gives other images


def test_output_reads_back_through_bop_dataset(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    argv = [
        "synth",
        "--mesh",
        "can",
        "--out",
        str(out),
        "--split",
        "test",
        "--num-images",
        "5",
        "--occlusion",
        "0.2-0.5",
        "--images-per-scene",
        "3",
        "--workers",
        "1",
        "--depth",
        *SMALL,
    ]
    assert cli_main(argv) == 0
    ds = BopDataset(out, "test")
    frames = ds.frames()
    assert [(f.scene_id, f.im_id) for f in frames] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
    info = ds.models_info[3]
    assert info.symmetries_continuous == ({"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]},)
    np.testing.assert_allclose(info.size_xyz, [66.0, 66.0, 120.0], atol=1e-3)
    model = load_mesh(ds.model_path(3))
    assert info.diameter_mm == pytest.approx(np.hypot(66.0, 120.0), rel=0.01)
    assert len(model.vertices) > 100
    for f in frames:
        (inst,) = f.instances
        m, mv = ds.mask(f, 0), ds.mask_visib(f, 0)
        assert inst.obj_id == 3
        assert 0.5 <= inst.visib_fract <= 0.8
        assert inst.visib_fract == pytest.approx(np.count_nonzero(mv) / np.count_nonzero(m))
        assert ds.rgb(f).shape == (120, 160, 3)
        depth = ds.depth_mm(f)
        assert np.all(np.abs(depth[mv] - inst.t_m2c[2]) < 70.0)


def test_refuses_to_overwrite_scenes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--mesh", "duck", "--out", str(tmp_path), "--num-images", "1", "--workers", "1", *SMALL]
    assert main(argv) == 0
    assert main(argv) == 2
    assert "exist" in capsys.readouterr().err
    assert main([*argv, "--first-scene", "1"]) == 0


def test_bad_arguments_are_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--mesh", "duck", "--out", str(tmp_path), "--num-images", "1", "--occlusion", "0.5-1"]) == 2
    assert main(["--mesh", str(tmp_path / "none.ply"), "--out", str(tmp_path), "--num-images", "1"]) == 2
    assert "occlusion" in capsys.readouterr().err


def test_parse_range() -> None:
    assert parse_range("0.2-0.6") == (0.2, 0.6)
    assert parse_range("0-0") == (0.0, 0.0)
    assert parse_range("-90-90") == (-90.0, 90.0)
    assert parse_range("600") == (600.0, 600.0)
    with pytest.raises(argparse.ArgumentTypeError):
        parse_range("0.6-0.2")
    with pytest.raises(argparse.ArgumentTypeError):
        parse_range("a-b")


def test_symmetry_flags() -> None:
    assert symmetries_from_flag("none", None) == ((), ())
    assert symmetries_from_flag("continuous", None)[1] == ({"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]},)
    discrete, _ = symmetries_from_flag("discrete-z:4", None)
    assert len(discrete) == 3
    np.testing.assert_allclose(discrete[1][:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    for S in discrete:
        np.testing.assert_allclose(np.linalg.matrix_power(S, 4), np.eye(4), atol=1e-9)
