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
