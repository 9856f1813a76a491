"""``patchpose fit`` end to end on a tiny recipe: renders, two phases, export, calibration, evaluation, card;
interrupted inside a phase and resumed; and its refusals, each one sentence."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from service.model import MODEL_FILE, OnnxModel
from training.checkpoint import CHECKPOINT_FILE, load_checkpoint
from training.fit import FitOptions, main, prepare_mesh
from training.fit_progress import FitProgress
from training.fit_state import STATE_FILE
from training.mesh import load_mesh
from training.recipe import load_recipe

TINY = Path(__file__).parent / "fit_recipes" / "tiny.toml"


def _argv(tmp_path: Path, *extra: str) -> list[str]:
    return [
        "--mesh", "duck", "--name", "tinyduck", "--recipe", str(TINY), "--budget", "10m",
        "--out", str(tmp_path / "models" / "tinyduck"), "--work", str(tmp_path / "work"),
        "--render-workers", "1", "--workers", "0", "--threads", "1", "--no-progress", *extra,
    ]  # fmt: skip


@pytest.mark.slow
def test_fit_makes_a_servable_model_and_resumes_after_an_interruption(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    advance = FitProgress.advance

    def interrupt_in_phase_2(self: FitProgress, fraction: float, label: str) -> None:
        if label == "phase 2/2: iteration 20/50":
            raise KeyboardInterrupt  # as Ctrl-C or SIGTERM there
        advance(self, fraction, label)

    with monkeypatch.context() as m:
        m.setattr(FitProgress, "advance", interrupt_in_phase_2)
        assert main(_argv(tmp_path)) == 130
    assert "--resume" in capsys.readouterr().err
    work, out = tmp_path / "work", tmp_path / "models" / "tinyduck"
    state = json.loads((work / STATE_FILE).read_text())
    assert list(state["done"]) == [
        "render:clean", "render:occ", "render:val", "render:calib", "render:test:unoccluded", "train:1"
    ]  # fmt: skip
    assert load_checkpoint(work / "runs" / "p2" / CHECKPOINT_FILE).iteration == 20  # saved on the interruption
    rendered = work / "data" / "r_clean" / "000000" / "scene_gt.json"
    stamp = rendered.stat().st_mtime_ns

    assert main(_argv(tmp_path)) == 2  # an existing fit is never restarted silently
    assert "pass --resume" in capsys.readouterr().err
    assert main(_argv(tmp_path, "--resume")) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "at iteration 20" in err  # phase 2 went on from its checkpoint
    assert load_checkpoint(work / "runs" / "p2" / CHECKPOINT_FILE).iteration == 50
    assert rendered.stat().st_mtime_ns == stamp  # finished steps are not run again

    model = OnnxModel.load(out / MODEL_FILE)
    assert model.meta.name == "tinyduck"
    assert model.meta.obj_id == 2  # the demo duck's sidecar id
    assert (out / "obj_000002.ply").is_file()
    assert load_recipe(out / "recipe.toml") == load_recipe(TINY)
    config = json.loads((out / "config.json").read_text())
    assert [p["network"]["fc_sizes"] for p in config["phases"]] == [[32, 32], [64, 32]]
    phases = {row["phase"] for row in csv.DictReader((out / "train_log.csv").open())}
    assert phases == {"1", "2"}
    validation = json.loads((out / "validation.json").read_text())
    assert validation["unoccluded"]["summary"]["n_instances"] == 2
    card = (out / "README.md").read_text()
    assert "| 2 | 50 | phase 1 | 5 |" in card  # the phases table
    assert "| unoccluded (`data/test_unoccluded`) | 2 |" in card  # the numbers table
    # five training iterations cannot calibrate: the card says so rather than a traceback
    assert (out / "rescale.json").is_file() or "Not calibrated" in card
    assert json.loads((work / STATE_FILE).read_text())["done"].keys() >= {"calibrate", "eval:unoccluded"}

    onnx_stamp = (out / MODEL_FILE).stat().st_mtime_ns
    assert main(_argv(tmp_path, "--resume")) == 0  # all done: nothing runs again
    assert (out / MODEL_FILE).stat().st_mtime_ns == onnx_stamp
    assert main([*_argv(tmp_path, "--resume"), "--symmetry", "continuous-z"]) == 2  # not the same fit
    assert "symmetry='auto'" in capsys.readouterr().err


def test_fit_refusals_are_one_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = _argv(tmp_path)
    mismatch = [*argv[: argv.index("--out") + 1], str(tmp_path / "models" / "other"), *argv[argv.index("--out") + 2 :]]
    assert main(mismatch) == 2
    assert "would name the model 'other'" in capsys.readouterr().err

    taken = tmp_path / "models" / "tinyduck"
    taken.mkdir(parents=True)
    (taken / "model.onnx").write_bytes(b"someone's model")
    assert main(argv) == 2
    assert "exists and is not empty" in capsys.readouterr().err

    obj = tmp_path / "cereal" / "cereal.obj"
    obj.parent.mkdir()
    obj.write_text("mtllib cereal.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    (obj.parent / "cereal.mtl").write_text("newmtl a\nmap_Kd ../../textures/cereal.png\n")
    bad_mesh = [
        *argv,
        "--mesh",
        str(obj),
        "--work",
        str(tmp_path / "work2"),
        "--out",
        str(tmp_path / "m2" / "tinyduck"),
    ]
    assert main(bad_mesh) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "textures/cereal.png" in err
    assert "--texture" in err


def test_a_mesh_in_metres_is_prepared_in_millimetres_and_a_suggested_symmetry_applied_on_request(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tm = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)  # metres, as many exporters write
    tm.visual = trimesh.visual.ColorVisuals(tm, vertex_colors=np.tile([180, 40, 40, 255], (len(tm.vertices), 1)))
    ply = tmp_path / "tin.ply"
    tm.export(ply)
    opts = FitOptions(mesh=str(ply), name="tin", out=tmp_path / "models" / "tin", work=tmp_path / "work")
    summary = prepare_mesh(opts, tmp_path / "mesh")
    err = capsys.readouterr().err
    assert "read as metres, scaled by 1000" in err
    assert "--symmetry continuous-z" in err  # suggested, printed ...
    assert summary["symmetry"] == "none"  # ... and not applied
    assert summary["diameter_mm"] == pytest.approx(np.hypot(60.0, 100.0), rel=1e-3)
    assert load_mesh(Path(summary["path"])).diameter_mm() == pytest.approx(summary["diameter_mm"], rel=1e-4)
    assert json.loads((tmp_path / "mesh" / "object.json").read_text())["symmetries_continuous"] == []

    applied = prepare_mesh(replace(opts, symmetry="suggested"), tmp_path / "mesh2")
    assert applied["symmetry"] == "continuous (--symmetry continuous-z)"
    sidecar = json.loads((tmp_path / "mesh2" / "object.json").read_text())
    assert sidecar["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
