"""``bench/suite_table.py`` on hand-written metrics files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.bench.scripts import load_script


def write(root: Path, obj: str, kind: str, bin_name: str, px: float | None, add: float | None) -> None:
    d = root / obj / f"{kind}_{bin_name}"
    d.mkdir(parents=True)
    summary = {"proj_2d_5px": px, "add_adi_10pct": add}
    (d / "metrics.json").write_text(json.dumps({"overall": {"summary": summary}}))


def test_table_rates_and_retention(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = load_script("suite_table")
    write(tmp_path, "box", "shapes", "0", 0.5, 0.2)
    write(tmp_path, "box", "shapes", "40-60", 0.4, 0.0)
    write(tmp_path, "box", "objects", "0", 0.0, None)
    write(tmp_path, "box", "objects", "40-60", 0.1, None)
    out = bench.table(tmp_path, ["box"], ["shapes", "objects"], ["0", "40-60"], "proj_2d_5px").splitlines()
    assert out[0] == "| object | occluders | 0 % | 40-60 % | kept at 40-60 % |"
    assert out[2] == "| box | shapes | 0.50 | 0.40 | 0.80 |"
    assert out[3] == "| box | objects | 0.00 | 0.10 | - |"  # nothing to keep of 0
    add = bench.table(tmp_path, ["box"], ["objects"], ["0", "40-60"], "add_adi_10pct").splitlines()
    assert add[2] == "| box | objects | - | - | - |"
    argv = [str(tmp_path), "--objects", "box", "--kinds", "shapes", "objects", "--bins", "0", "40-60"]
    assert bench.main(argv) == 0
    assert "| box | shapes | 0.50 | 0.40 | 0.80 |" in capsys.readouterr().out
    assert bench.main([*argv[:-2], "0", "20-40"]) == 2


def test_several_methods_get_a_method_column_a_wins_table_and_a_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bench = load_script("suite_table")
    ours, base = tmp_path / "ours", tmp_path / "base"
    for b, (o, x) in {"0": (0.9, 0.8), "20-40": (0.6, 0.5), "40-60": (0.3, 0.4)}.items():
        write(ours, "box", "objects", b, o, o / 2)
        write(base, "box", "objects", b, x, x / 4)
    roots = {"ours": ours, "base": base}
    out = bench.comparison_table(roots, ["box"], ["objects"], ["0", "40-60"], "proj_2d_5px").splitlines()
    assert out[0] == "| object | occluders | method | 0 % | 40-60 % | kept at 40-60 % |"
    assert out[2:] == ["| box | objects | ours | 0.90 | 0.30 | 0.33 |", "| box | objects | base | 0.80 | 0.40 | 0.50 |"]
    wins = bench.wins_table(roots, ["box"], ["objects"], ["0", "20-40", "40-60"])
    assert "| box | objects | 20-40 % |" in wins  # at 40-60 % ours loses on 2D, so that bin is not won
    assert "ours beats every other method on 1 of 2 occluded cells." in wins
    png = tmp_path / "cmp.png"
    argv = [str(ours), str(base), "--labels", "ours", "base", "--objects", "box", "--kinds", "objects"]
    assert bench.main([*argv, "--bins", "0", "20-40", "40-60", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| box | objects | base | 0.80 | 0.50 | 0.40 | 0.50 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        bench.main([*argv[:3], "--labels", "ours", "--objects", "box"])


def test_summary_pools_the_occluder_kinds_and_the_occluded_bins(tmp_path: Path) -> None:
    bench = load_script("suite_table")
    root = tmp_path / "ours"
    for kind, (r0, r20, r40) in {"shapes": (0.8, 0.6, 0.2), "objects": (0.6, None, 0.4)}.items():
        write(root, "can", kind, "0", r0, 0.1)
        write(root, "can", kind, "20-40", r20, 0.1)
        write(root, "can", kind, "40-60", r40, 0.1)
    out = bench.summary_table({"ours": root}, ["can"], ["shapes", "objects"], ["0", "20-40", "40-60"], "proj_2d_5px")
    lines = out.splitlines()
    assert lines[0] == "| object | method | unoccluded | occluded (20-40 %, 40-60 %) | 40-60 % | kept |"
    # unoccluded (0.8 + 0.6) / 2; occluded over the three known cells (0.6 + 0.2 + 0.4) / 3; kept 0.3 / 0.7
    assert lines[2] == "| can | ours | 0.70 | 0.40 | 0.30 | 0.43 |"
    # a suite evaluated without the 40-60 % bin: its column and "kept" stay empty, nothing missing is read
    light = tmp_path / "light"
    write(light, "can", "shapes", "0", 0.8, 0.1)
    write(light, "can", "shapes", "20-40", 0.6, 0.1)
    table = bench.summary_table({"ours": light}, ["can"], ["shapes"], ["0", "20-40"], "proj_2d_5px")
    assert table.splitlines()[2] == "| can | ours | 0.80 | 0.60 | - | - |"


def test_ar_and_the_add_s_auc_get_tables_and_a_combined_cell(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bench = load_script("suite_table")
    for b, (px, add, ar) in {"0": (0.9, 0.8, 0.7), "40-60": (0.45, 0.3, 0.35)}.items():
        d = tmp_path / "can" / f"objects_{b}"
        d.mkdir(parents=True)
        summary = {"proj_2d_5px": px, "add_adi_10pct": add, "ar": ar, "auc_add_adi_10cm": ar + 0.1}
        (d / "metrics.json").write_text(json.dumps({"overall": {"summary": summary}}))
    cells = bench.combined_table(tmp_path, ["can"], ["objects"], ["0", "40-60"], bench.CELL_METRICS).splitlines()
    assert cells[0] == "| object | occluders | 0 % | 40-60 % | kept at 40-60 % |"
    assert cells[2] == "| can | objects | 0.90 / 0.80 / 0.70 | 0.45 / 0.30 / 0.35 | 0.50 |"  # kept: of 2D
    ar = bench.table(tmp_path, ["can"], ["objects"], ["0", "40-60"], "ar").splitlines()
    assert ar[2] == "| can | objects | 0.70 | 0.35 | 0.50 |"
    assert bench.main([str(tmp_path), "--objects", "can", "--kinds", "objects", "--bins", "0", "40-60"]) == 0
    out = capsys.readouterr().out
    assert "AUC ADD(-S) (0-10 cm)\n\n| object | occluders | 0 % | 40-60 % | kept at 40-60 % |" in out
    assert "| can | objects | 0.80 | 0.45 | 0.56 |" in out
    assert "2D < 5 px / AD{D|I} < 10 % / AR\n" in out
    assert "AR, pooled over the occluder kinds" in out
    # an evaluation from before AR (or without depth) reads "-"
    old = tmp_path / "old"
    write(old, "can", "objects", "0", 0.9, 0.8)
    assert bench.table(old, ["can"], ["objects"], ["0"], "ar").splitlines()[2] == "| can | objects | - | - |"
