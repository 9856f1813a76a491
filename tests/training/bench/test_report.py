"""training.bench.report and .plot: the JSON, the markdown and the PNG of a hand-made run."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from training.bench.cli import write_outputs
from training.bench.latency import STAGE_KEYS
from training.bench.plot import DPI
from training.bench.report import markdown
from training.bench.results import (
    BatchRate,
    BenchResult,
    Cell,
    Machine,
    MatmulRate,
    ModelThroughput,
    Roofline,
    ServerMemory,
)

PIPELINES = ("default", "paper")
SCENARIOS = ("region, box", "detection, all 3")
TRANSPORTS = ("in-process", "http")
CONCURRENCY = (1, 4)


def cell(pipeline: str, scenario: str, transport: str, c: int) -> Cell:
    p50 = (400.0 if pipeline == "default" else 50.0) * (1.1 if transport == "http" else 1.0) * c
    return Cell(
        pipeline=pipeline,
        scenario=scenario,
        objects=None if "all" in scenario else "box",
        region=scenario.startswith("region"),
        transport=transport,
        concurrency=c,
        n=10,
        errors=0,
        error_statuses={},
        wall_s=5.0,
        p50_ms=p50,
        p95_ms=p50 * 1.2,
        p99_ms=p50 * 1.3,
        mean_ms=p50,
        throughput_rps=2.0 * c,
        stages_ms={k: p50 / 10 for k in STAGE_KEYS},
        patches_per_request=64.0,
        mean_batch_patches=64.0 * c,
        model_bound_rps=20.0,
        bound_fraction=0.1 * c,
    )


def hand_made() -> BenchResult:
    rates = [BatchRate(b, 10, 5, b / 1000.0, b / 1100.0, 1000.0, 1100.0, 21.6, 0.36) for b in (1, 4, 16, 64, 256)]
    return BenchResult(
        command="patchpose bench --out docs/performance",
        started="2025-01-01T00:00:00+00:00",
        wall_s=321.0,
        machine=Machine("Test CPU", 2, 2, ["avx2"], "3.11.0", {"numpy": "2.0"}, (0.5, 0.4, 0.3), (1.5, 1.0, 0.8)),
        options={"repeats": 5},
        image="models/box/samples/x.png",
        region={"x": 10, "y": 20, "w": 108, "h": 108},
        roofline=Roofline(
            2, [MatmulRate("numpy", 1024, 2, 5, 30.0, 60.0)], [MatmulRate("onnxruntime", 1024, 2, 5, 15.0, 120.0)]
        ),
        model=ModelThroughput("box", "models/box/model.onnx", 2, 21_600_000, {"Conv": 12_000_000}, "by hand", rates),
        cells=[cell(p, s, t, c) for p in PIPELINES for t in TRANSPORTS for s in SCENARIOS for c in CONCURRENCY],
        memory=[ServerMemory("default", 200.0, 220.0, 300.0), ServerMemory("paper", 190.0, 200.0, 250.0)],
    )


def test_the_outputs_are_written_and_the_json_holds_every_figure(tmp_path: Path) -> None:
    result = hand_made()
    json_path, md_path, png_path = write_outputs(result, tmp_path / "docs" / "performance")
    assert (json_path.name, md_path.name) == ("performance.json", "performance.md")
    assert png_path == tmp_path / "docs" / "performance" / "bench.png"
    data = json.loads(json_path.read_text())
    assert len(data["cells"]) == len(result.cells)
    assert data["roofline"]["gflops"] == 60.0
    assert data["roofline"]["onnxruntime_gflops"] == 120.0
    assert data["model"]["model_bound_patches_per_s"] == 1000.0
    assert data["machine"]["load_end"] == [1.5, 1.0, 0.8]
    png = cv2.imdecode(np.frombuffer(png_path.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None
    assert png.shape[:2] == (round(5.2 * DPI), round(19.0 * DPI))
    md = md_path.read_text()
    assert "](performance/bench.png)" in md


def test_the_markdown_starts_with_the_command_and_has_a_row_per_cell(tmp_path: Path) -> None:
    result = hand_made()
    md = markdown(result, None, tmp_path / "performance.md")
    assert md.splitlines()[:5] == ["# Performance", "", "Written by", "", "```sh"]
    assert md.splitlines()[5] == result.command
    for c in result.cells:
        assert f"| {c.pipeline} | {c.scenario} | {c.transport} | {c.concurrency} | {c.n} |" in md
    assert "0.50 / 0.40 / 0.30 at the start, 1.50 / 1.00 / 0.80 at the end" in md
    assert "![" not in md


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_figures_of_record_are_ratios_within_the_run(scenario: str, tmp_path: Path) -> None:
    md = markdown(hand_made(), None, tmp_path / "performance.md")
    # default / paper p50 at c=1: 400 / 50; HTTP / in-process: 1.1; throughput at c=4 / c=1: 4
    assert f"| {scenario} | in-process | 400 | 50 | 8.00 |" in md
    assert f"| default | {scenario} | 400 | 1.10 | 64 | 8.00 | 4.00 | 20.0 | 0.40 |" in md
    for batch in (1, 4, 16, 64, 256):
        assert f"| {batch} | " in md
    assert "| default | 200 | 220 | 300 |" in md
