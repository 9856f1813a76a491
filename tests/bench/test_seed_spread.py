"""``bench/seed_spread.py`` on hand-written metrics files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.bench.scripts import load_script


def summary(n: int, px: float | None, add: float | None) -> dict[str, object]:
    return {"n_instances": n, "proj_2d_5px": px, "add_adi_10pct": add}


def write(run: Path, seed: int, bins: dict[str, tuple[int, float | None, float | None]], num_patches: int = 64) -> Path:
    """A run whose ``all`` summary is ``bins["all"]`` and whose occlusion bins are the rest (plus an empty one)."""
    run.mkdir(parents=True)
    by_occlusion = {b: summary(*v) for b, v in bins.items() if b != "all"}
    by_occlusion["80-100 %"] = summary(0, None, None)
    metrics = {
        "split": "test",
        "config": {"seed": seed, "num_patches": num_patches},
        "overall": {"summary": summary(*bins["all"]), "by_occlusion": by_occlusion},
    }
    (run / "metrics.json").write_text(json.dumps(metrics))
    return run


def test_means_ranges_and_retention(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = load_script("seed_spread")
    unocc = [
        write(tmp_path / f"u{s}", s, {"all": (4, px, 0.5), "0 %": (4, px, 0.5)}) for s, px in enumerate([1.0, 0.5])
    ]
    occ = [
        write(tmp_path / f"o{s}", s, {"all": (4, 0.5, add), "20-40 %": (2, 0.5, add), "40-60 %": (2, px, 0.0)})
        for s, (px, add) in enumerate([(0.25, 0.0), (0.5, 0.5)])
    ]
    out = bench.table({"u": [bench.load(r) for r in unocc], "o": [bench.load(r) for r in occ]}, "u").splitlines()
    assert out[2] == "| u | 2 | all | 4 | 0.750 (0.500–1.000) | 0.500 (0.500–0.500) |"
    assert out[4] == "| o | 2 | all | 4 | 0.500 (0.500–0.500) | 0.250 (0.000–0.500) |"
    assert out[6] == "| o | 2 | 40-60 % | 2 | 0.375 (0.250–0.500) | 0.000 (0.000–0.000) |"
    assert not any("80-100 %" in line for line in out)  # a bin without instances is no row
    assert out[-1] == "o: kept at 40-60 % of u's 2D rate, over the seeds' means: 0.50"  # 0.375 / 0.75
    argv = ["--set", f"u={unocc[0]},{unocc[1]}", "--set", f"o={occ[0]},{occ[1]}", "--unoccluded", "u"]
    assert bench.main(argv) == 0
    assert "| o | 2 | 20-40 % | 2 | 0.500 (0.500–0.500) | 0.250 (0.000–0.500) |" in capsys.readouterr().out


def test_a_missing_rate_reads_as_no_rate() -> None:
    bench = load_script("seed_spread")
    assert bench.Spread.of([0.5, None]).cell() == "-"
    assert bench.Spread.of([0.2, 0.4]) == bench.Spread(pytest.approx(0.3), 0.2, 0.4)


def test_runs_of_other_renders_or_one_seed_twice_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bench = load_script("seed_spread")
    a = write(tmp_path / "a", 0, {"all": (4, 1.0, 1.0), "0 %": (4, 1.0, 1.0)})
    b = write(tmp_path / "b", 1, {"all": (5, 1.0, 1.0), "0 %": (5, 1.0, 1.0)})
    c = write(tmp_path / "c", 0, {"all": (4, 1.0, 1.0), "0 %": (4, 1.0, 1.0)})
    with pytest.raises(bench.SeedSpreadError, match="different renders"):
        bench.set_spread([bench.load(a), bench.load(b)])
    with pytest.raises(bench.SeedSpreadError, match="repeat a seed"):
        bench.set_spread([bench.load(a), bench.load(c)])
    d = write(tmp_path / "d", 1, {"all": (4, 1.0, 1.0), "0 %": (4, 1.0, 1.0)}, num_patches=128)
    with pytest.raises(bench.SeedSpreadError, match="configuration"):
        bench.set_spread([bench.load(a), bench.load(d)])
    assert bench.main(["--set", f"x={a},{c}"]) == 2
    assert "repeat a seed" in capsys.readouterr().err
    assert bench.main(["--set", f"x={tmp_path / 'none'}"]) == 2
    with pytest.raises(SystemExit):
        bench.main(["--set", "no-runs="])
    with pytest.raises(SystemExit):
        bench.main(["--set", f"x={a}", "--unoccluded", "y"])
