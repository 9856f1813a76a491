"""The training steps ``patchpose fit`` runs, each on the existing commands' functions (never a subprocess
command line; the renders are :mod:`training.fit_render`'s).

* :func:`link_phase_split`: a phase's training split, links to its render sets' scene folders;
* :func:`train_phase`: one ``patchpose train`` run (:func:`training.train.prepare_run`,
  :func:`training.train.run_training`);
* :func:`measure_throughput`: a few renders and a few iterations per network width, timed (:mod:`training.budget`).

Every path is the work directory's: ``data/`` (one BOP root: ``r_<render set>``, ``val``, ``calib``,
``test_<test set>``, ``p<k>`` splits), ``runs/p<k>/`` (the phases' checkpoints and logs).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch

from training.budget import Throughput, width_key
from training.checkpoint import CHECKPOINT_FILE
from training.fit_render import Machine, render, render_split
from training.recipe import Phase, Recipe, RenderSet
from training.train import DistContext, parse_args, prepare_run, run_training

DATA_DIR = "data"
RUNS_DIR = "runs"
PROBE_DIR = "probe"


def link_phase_split(root: Path, recipe: Recipe, k: int) -> str:
    """``root/p<k+1>``: links to the scene folders of phase ``k``'s render sets (0-based ``k``); its split name."""
    split = f"p{k + 1}"
    out = Path(root) / split
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for name in recipe.phases[k].data:
        src = Path(root) / render_split(name)
        for scene in sorted(p for p in src.iterdir() if p.is_dir()):
            (out / scene.name).symlink_to(Path("..") / src.name / scene.name)
    return split


def run_dir(work: Path, k: int) -> Path:
    return Path(work) / RUNS_DIR / f"p{k + 1}"


def train_phase(
    work: Path,
    recipe: Recipe,
    k: int,
    name: str,
    machine: Machine,
    obj_id: int,
    on_step: Callable[[int], None] | None = None,
    val_images: int | None = None,
) -> Path:
    """Train phase ``k`` (0-based) of ``recipe`` in ``runs/p<k+1>``, resuming its checkpoint; the checkpoint's path."""
    p: Phase = recipe.phases[k]
    root = Path(work) / DATA_DIR
    split = link_phase_split(root, recipe, k)
    out = run_dir(work, k)
    n_val = recipe.validation.num_images if val_images is None else val_images
    argv = [
        "--dataset", str(root), "--object", str(obj_id), "--out", str(out), "--name", name,
        "--train-split", split, "--val-split", "val", "--val-images", str(n_val),
        "--iterations", str(p.iterations), "--batch-size", str(recipe.batch_size), "--lr", str(p.lr),
        "--warmup", str(p.warmup), "--sigma-px", str(p.sigma_px), "--fc-sizes", str(p.fc_sizes[0]),
        str(p.fc_sizes[1]), "--rotation-deg", str(p.rotation_deg), "--val-every", str(p.val_every),
        "--preset", recipe.preset, "--seed", str(recipe.seed), "--workers", str(machine.workers),
        "--threads", str(machine.threads), "--resume", "--no-progress",
    ]  # fmt: skip
    if p.init == "previous":
        argv += ["--init", str(run_dir(work, k - 1) / CHECKPOINT_FILE)]
    args = parse_args(argv)
    inputs, cfg = prepare_run(args)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    resume = (out / CHECKPOINT_FILE).is_file()  # an interrupted phase goes on from its checkpoint
    run_training(inputs, cfg, out, DistContext(0, 1, device), resume, progress=False, init=args.init, on_step=on_step)
    return out / CHECKPOINT_FILE


PROBE_RENDERS = (1, 5)
"""The probe renders twice, 1 and 5 images: the difference is the per-image time without the start-up."""
PROBE_WARMUP, PROBE_STEPS = 3, 8


def _stamp(stamps: list[float], _iteration: int) -> None:
    stamps.append(time.perf_counter())


def measure_throughput(mesh: Path, work: Path, recipe: Recipe, machine: Machine, obj_id: int) -> Throughput:
    """Render a few images (in one process: the estimate of a parallel render is pessimistic) and train a few
    iterations of each network width of ``recipe``, timed; the probe's files are removed after."""
    probe = Path(work) / PROBE_DIR
    times = []
    one_process = Machine(1, machine.workers, machine.threads)  # a pool's start-up would swamp a few renders
    for n in PROBE_RENDERS:
        times.append(render(mesh, probe / DATA_DIR, "train", n, (0.0, 0.5), 999, "train", one_process, obj_id=obj_id))
    render_s = max((times[1] - times[0]) / (PROBE_RENDERS[1] - PROBE_RENDERS[0]), 1e-3)
    train_s: dict[str, float] = {}
    for p in recipe.phases:
        key = width_key(p.fc_sizes)
        if key in train_s:
            continue
        stamps: list[float] = []
        probe_recipe = Recipe(
            name="probe", description="", renders=(RenderSet("probe", 5, (0.0, 0.5), 0, 0),),
            phases=(Phase(PROBE_WARMUP + PROBE_STEPS, ("probe",), "scratch", p.lr, 1, p.sigma_px, p.fc_sizes,
                          p.rotation_deg, PROBE_WARMUP + PROBE_STEPS),),
            validation=recipe.validation, calibration=recipe.calibration, tests=(), batch_size=recipe.batch_size,
            preset=recipe.preset,
        )  # fmt: skip
        probe_work = probe / key
        (probe_work / DATA_DIR).mkdir(parents=True, exist_ok=True)
        link = probe_work / DATA_DIR / render_split("probe")
        if not link.exists():
            link.symlink_to((probe / DATA_DIR / "train").resolve())
        models = probe_work / DATA_DIR / "models"
        if not models.exists():
            models.symlink_to((probe / DATA_DIR / "models").resolve())
        train_phase(probe_work, probe_recipe, 0, "probe", machine, obj_id, partial(_stamp, stamps), 0)
        train_s[key] = (stamps[-1] - stamps[PROBE_WARMUP - 1]) / PROBE_STEPS
    shutil.rmtree(probe)
    return Throughput(render_s_per_image=render_s, train_s_per_iteration=train_s)
