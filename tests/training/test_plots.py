"""Accuracy-curve plots: the series hold the right values for known errors; the PNGs have the expected size."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import pytest

from service.cli import main as cli_main
from tests.onnx_fixture import build_fixture_model
from tests.training.eval.test_calibration import KNOWN as KNOWN_POSED
from tests.training.eval.test_calibration import instance
from tests.training.eval.tiny_bop import write_tiny_bop
from training.eval.calibration import calibration
from training.eval.cli import main as eval_main
from training.eval.report import CALIBRATION_PLOT_FILE, CURVES_FILE, METRICS_FILE, PLOT_FILES
from training.eval.scoring import InstanceResult
from training.eval.stats import curves, curves_by_occlusion
from training.plots import (
    DPI,
    PANEL_IN,
    PlotError,
    bin_series,
    calibration_of,
    method_series,
    plot_bins,
    plot_calibration,
    plot_comparison,
    write_eval_plots,
)

INF = float("inf")
# (visib_fract, 2D error px, ADD mm); the diameter is 100 mm
KNOWN = [(1.0, 1.0, 4.0), (1.0, 3.0, 20.0), (0.5, 2.0, 8.0), (0.5, INF, INF)]
PANEL_PX = (round(PANEL_IN[0] * DPI), round(PANEL_IN[1] * DPI))


def result(visib: float, proj: float, add: float, model: str = "obj") -> InstanceResult:
    return InstanceResult(
        model=model,
        scene_id=0,
        im_id=0,
        obj_id=1,
        visib_fract=visib,
        diameter_mm=100.0,
        symmetric=False,
        pose=None,
        detected=False,
        proj_2d_px=proj,
        add_mm=add,
        adi_mm=add,
        rot_deg=INF,
        trans_mm=INF,
        time_s=None,
        timings=None,
    )


def curves_json(rows: list[tuple[float, float, float]], model: str = "obj") -> dict[str, Any]:
    """What ``evaluate_models`` puts into ``curves.json`` for one model's results."""
    rs = [result(*r, model=model) for r in rows]
    by_occ = curves_by_occlusion(rs)
    return {
        "objects": {model: curves(rs)},
        "overall": curves(rs),
        "by_occlusion": {"objects": {model: by_occ}, "overall": by_occ},
    }


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def write_eval_dir(path: Path, content: dict[str, Any]) -> Path:
    path.mkdir(parents=True)
    (path / CURVES_FILE).write_text(json.dumps(content))
    return path


def test_bin_series_of_known_errors() -> None:
    c = json.loads(json.dumps(curves_json(KNOWN)))  # as read back from the file
    s2d = {s.label: s for s in bin_series(c, "2d")}
    assert list(s2d) == ["all", "0 %", "40-60 %"]  # empty bins are left out
    assert [s.n for s in s2d.values()] == [4, 2, 2]
    everything, unoccluded, occluded = s2d.values()
    assert everything.thresholds[0] == 0.0
    assert everything.thresholds[-1] == 50.0
    assert everything.value_at(1.0) == 0.0  # strictly below the threshold
    assert everything.value_at(1.5) == 0.25
    assert everything.value_at(2.5) == 0.5
    assert everything.value_at(50.0) == 0.75  # the missing pose never counts
    assert unoccluded.value_at(3.5) == 1.0
    assert occluded.value_at(2.5) == 0.5
    assert occluded.value_at(50.0) == 0.5
    sadd = {s.label: s for s in bin_series(c, "add", obj="obj")}
    assert sadd["all"].thresholds[-1] == 0.5
    assert sadd["all"].value_at(0.1) == 0.5  # 4 and 8 mm of a 100 mm diameter
    assert sadd["all"].value_at(0.25) == 0.75
    assert sadd["0 %"].value_at(0.05) == 0.5


def test_method_series_and_missing_data() -> None:
    a, b = curves_json(KNOWN), curves_json(KNOWN[:2])
    series = method_series([("A", a), ("B", b)], "2d", subset="40-60 %")
    assert [s.label for s in series] == ["A"]  # B has no occluded instance
    assert [s.label for s in method_series([("A", a), ("B", b)], "2d")] == ["A", "B"]
    with pytest.raises(PlotError, match="no object"):
        bin_series(a, "2d", obj="nope")
    with pytest.raises(PlotError, match="re-run"):
        bin_series({"objects": a["objects"], "overall": a["overall"]}, "2d")


def test_plots_are_pngs_of_the_expected_size(tmp_path: Path) -> None:
    c = curves_json(KNOWN)
    assert png_size(plot_bins(c, "2d", tmp_path / "one.png")) == PANEL_PX
    two = plot_bins(c, "add", tmp_path / "two.png", objects=[None, "obj"])
    assert png_size(two) == (2 * PANEL_PX[0], PANEL_PX[1])
    cmp = plot_comparison([("A", c), ("B", curves_json(KNOWN[:2]))], tmp_path / "cmp.png")
    assert png_size(cmp) == (3 * PANEL_PX[0], 2 * PANEL_PX[1])  # all, 0 %, 40-60 % x (2D, AD{D|I})
    written = write_eval_plots(write_eval_dir(tmp_path / "ev", c))
    assert [p.name for p in written] == list(PLOT_FILES)
    assert all(png_size(p) == PANEL_PX for p in written)


def test_plot_curves_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = write_eval_dir(tmp_path / "a", curves_json(KNOWN))
    b = write_eval_dir(tmp_path / "b", curves_json(KNOWN[:2]))
    out = tmp_path / "cmp" / "methods.png"
    argv = ["plot-curves", "--eval", str(a), str(b), "--labels", "ours", "baseline", "--out", str(out)]
    assert cli_main(argv) == 0
    assert png_size(out) == (3 * PANEL_PX[0], 2 * PANEL_PX[1])
    assert cli_main([*argv[:-2], "--labels", "one", "--out", str(out)]) == 2
    assert cli_main([*argv, "--subsets", "all", "40-60 %"]) == 0  # only these panels, in this order
    assert png_size(out) == (2 * PANEL_PX[0], 2 * PANEL_PX[1])
    assert cli_main([*argv, "--subsets", "60-80 %"]) == 2  # empty in both
    old = write_eval_dir(tmp_path / "old", {k: v for k, v in curves_json(KNOWN).items() if k != "by_occlusion"})
    assert cli_main(["plot-curves", "--eval", str(old), "--out", str(out), "--metrics", "2d"]) == 2
    assert "re-run" in capsys.readouterr().err


def metrics_json(objects: dict[str, list[InstanceResult]]) -> dict[str, Any]:
    """The calibration parts of what ``evaluate_models`` puts into ``metrics.json``."""
    pooled = [r for rs in objects.values() for r in rs]
    return {
        "objects": {name: {"calibration": calibration(rs)} for name, rs in objects.items()},
        "overall": {"calibration": calibration(pooled)},
    }


def test_eval_plots_write_calibration_only_with_calibration(tmp_path: Path) -> None:
    unposed = [instance(None, INF, INF)]
    content = json.loads(json.dumps(metrics_json({"obj": KNOWN_POSED})))  # as read back from the file
    ev = write_eval_dir(tmp_path / "ev", curves_json(KNOWN))
    (ev / METRICS_FILE).write_text(json.dumps(content))
    written = write_eval_plots(ev)
    assert [p.name for p in written] == [*PLOT_FILES, CALIBRATION_PLOT_FILE]
    assert png_size(ev / CALIBRATION_PLOT_FILE) == (PANEL_PX[0], 2 * PANEL_PX[1])  # curves above reliability
    cases: list[tuple[str, dict[str, Any] | None]] = [("none", None), ("old", {"objects": {"obj": {}}, "overall": {}})]
    for name, metrics in cases:
        path = write_eval_dir(tmp_path / name, curves_json(KNOWN))
        if metrics is not None:
            (path / METRICS_FILE).write_text(json.dumps(metrics))
        assert [p.name for p in write_eval_plots(path)] == list(PLOT_FILES)
        assert not (path / CALIBRATION_PLOT_FILE).exists()
    # two objects: pooled and the one with poses get a column, the one without poses none
    two = metrics_json({"obj": KNOWN_POSED, "blind": unposed})
    a, b = curves_json(KNOWN, "obj"), curves_json(KNOWN[:2], "blind")
    objs = {**a["objects"], **b["objects"]}
    by_occ = {"objects": {**a["by_occlusion"]["objects"], **b["by_occlusion"]["objects"]}, "overall": {}}
    ev2 = write_eval_dir(tmp_path / "two", {"objects": objs, "overall": a["overall"], "by_occlusion": by_occ})
    (ev2 / METRICS_FILE).write_text(json.dumps(two))
    assert write_eval_plots(ev2)[-1].name == CALIBRATION_PLOT_FILE
    assert png_size(ev2 / CALIBRATION_PLOT_FILE) == (2 * PANEL_PX[0], 2 * PANEL_PX[1])
    assert calibration_of(two, "blind") is None
    with pytest.raises(PlotError, match="no calibration"):
        plot_calibration(two, tmp_path / "bad.png", ["blind"])
    with pytest.raises(PlotError, match="no object"):
        calibration_of(two, "nope")


def test_eval_plots_flag(tmp_path: Path) -> None:
    write_tiny_bop(tmp_path / "bop")
    build_fixture_model(tmp_path / "models")
    out = tmp_path / "eval"
    argv = ["--dataset", str(tmp_path / "bop"), "--models", str(tmp_path / "models"), "--out", str(out)]
    assert eval_main([*argv, "--gt-region", "--num-patches", "16", "--plots", "--no-progress"]) == 0
    assert all(png_size(out / name) == PANEL_PX for name in PLOT_FILES)
    assert json.loads((out / METRICS_FILE).read_text())["objects"]["fixture"]["calibration"] is not None
    assert png_size(out / CALIBRATION_PLOT_FILE) == (PANEL_PX[0], 2 * PANEL_PX[1])
    by_occ = json.loads((out / CURVES_FILE).read_text())["by_occlusion"]
    assert by_occ["overall"]["0 %"]["n_instances"] == 2
