"""``patchpose bench``: its options, and short runs end to end against the fixture models."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from service.cli import SUBCOMMANDS
from tests.onnx_fixture import MESH_FILE, SMALL_CAMERA, build_fixture_model
from tests.service.conftest import png_bytes, synthetic_image
from training.bench.cli import build_parser, main, plan_from_args
from training.bench.servers import read_rss_mib


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ape`` (with a mesh and a sample image) and ``can``, both of the sample images' camera (320 x 240)."""
    root = tmp_path_factory.mktemp("models")
    ape = build_fixture_model(root, "ape", obj_id=1, mesh_file=MESH_FILE, camera=SMALL_CAMERA)
    build_fixture_model(root, "can", obj_id=4, camera=SMALL_CAMERA)
    (ape.parent / "samples").mkdir()
    (ape.parent / "samples" / "a.png").write_bytes(png_bytes(synthetic_image()))
    (ape.parent / "samples" / "b.png").write_bytes(png_bytes(synthetic_image()))
    return root


@pytest.fixture
def fixture_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """The service tests' settings (tests/service/conftest.py), for the in-process app and the server alike."""
    monkeypatch.setenv("PATCHPOSE_REFINE", "false")  # the synthetic image is not a render of the fixture's box
    monkeypatch.setenv("PATCHPOSE_WARMUP_BATCH_SIZES", "[1]")
    monkeypatch.setenv("PATCHPOSE_MAX_DELAY_MS", "1")
    monkeypatch.delenv("PATCHPOSE_PIPELINE", raising=False)


def test_the_command_is_registered() -> None:
    assert SUBCOMMANDS["bench"][:2] == ("training.bench.cli", "main")


def test_quick_is_short_and_explicit_options_win(models: Path) -> None:
    quick = plan_from_args(build_parser().parse_args(["--models", str(models), "--object", "ape", "--quick"]))
    assert (quick.concurrency, quick.detection, quick.repeats) == ((1, 4), False, 2)
    assert quick.image == models / "ape" / "samples" / "b.png"  # the last sample by name
    full = plan_from_args(build_parser().parse_args(["--models", str(models), "--object", "ape"]))
    assert (full.concurrency, full.detection, full.transports, full.pipelines) == (
        (1, 4, 16),
        True,
        ("in-process", "http"),
        ("default", "paper"),
    )
    args = ["--models", str(models), "--object", "ape", "--quick", "--concurrency", "2,3", "--repeats", "7"]
    mine = plan_from_args(build_parser().parse_args(args))
    assert (mine.concurrency, mine.repeats) == ((2, 3), 7)


def test_bad_options_are_refused(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--concurrency", "0,4"])
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--transports", "grpc"])
    assert "grpc" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="pass --image"):
        plan_from_args(build_parser().parse_args(["--models", str(models), "--object", "can"]))


def run_bench(tmp_path: Path, models: Path, *extra: str) -> dict[str, Any]:
    out = tmp_path / "perf"
    assert main(["--models", str(models), "--object", "ape", "--out", str(out), "--quick", *extra]) == 0
    assert out.with_suffix(".md").is_file()
    assert (out / "bench.png").is_file()
    data: dict[str, Any] = json.loads(out.with_suffix(".json").read_text())
    return data


@pytest.mark.usefixtures("fixture_env")
def test_a_quick_run_in_process_measures_every_cell(tmp_path: Path, models: Path) -> None:
    data = run_bench(tmp_path, models, "--transports", "in-process")
    assert [r["batch"] for r in data["model"]["rates"]] == [1, 4, 16, 64, 256]
    assert data["model"]["name"] == "ape"
    assert data["roofline"]["threads"] >= 1
    cells = {(c["pipeline"], c["scenario"], c["concurrency"]): c for c in data["cells"]}
    assert set(cells) == {
        (p, s, c) for p in ("default", "paper") for s in ("region, ape", "region, all 2") for c in (1, 4)
    }
    for (_, scenario, c), cell in cells.items():
        assert cell["errors"] == 0
        assert cell["n"] >= max(2, c)  # --quick's repeats, and every client answered at least once
        assert cell["transport"] == "in-process"
        # 64 patches per region and model: the fixture models carry no rescale calibration
        assert cell["patches_per_request"] == (64 if scenario == "region, ape" else 128)
        assert cell["p50_ms"] <= cell["p95_ms"] <= cell["p99_ms"]
        assert set(cell["stages_ms"]) >= {"decode_ms", "infer_ms", "pnp_ms", "total_ms"}
    assert data["memory"] == []
    md = (tmp_path / "perf.md").read_text()
    assert "| paper | region, all 2 | in-process | 4 |" in md


@pytest.mark.slow
@pytest.mark.usefixtures("fixture_env")
def test_a_real_server_answers_and_its_memory_is_read(tmp_path: Path, models: Path) -> None:
    args = ["--transports", "http", "--pipelines", "paper", "--concurrency", "1", "--repeats", "1"]
    data = run_bench(tmp_path, models, *args, "--duration-s", "0")
    assert [(c["scenario"], c["transport"], c["n"], c["errors"]) for c in data["cells"]] == [
        ("region, ape", "http", 1, 0),
        ("region, all 2", "http", 1, 0),
    ]
    (mem,) = data["memory"]
    assert 0 < mem["ready_mib"] <= mem["peak_mib"]
    assert (tmp_path / "perf" / "server_paper.log").is_file()


def test_rss_is_read_from_proc() -> None:
    rss, peak = read_rss_mib(os.getpid())
    assert rss is not None
    assert peak is not None
    assert 0 < rss <= peak
    assert read_rss_mib(2**30) == (None, None)
