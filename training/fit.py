"""``patchpose fit``: one object's model from its mesh, in one resumable command.

::

    patchpose fit --mesh my.ply --name mine [--recipe default] [--budget 2h] [--symmetry ...]
                  [--units-to-mm F] [--texture IMG] [--out models/mine] [--work runs/fit_mine] [--resume]

It prepares the mesh (:func:`prepare_mesh`: textures found or an error naming the file, the unit judged
from the size, a symmetry suggested), measures this machine and scales the recipe
(:mod:`training.recipe`, ``training/recipes/``) to the budget (:mod:`training.budget`), then runs its
steps through the existing commands' functions: the renders (training sets, validation, calibration,
test sets), each training phase, the export, the calibration, the evaluation of the test sets and the
model card. ``--out`` is then ready to serve.

Every step done is recorded in ``WORK/fit_state.json`` (:mod:`training.fit_state`); ``--resume`` runs the
steps not done yet, a training phase from its last checkpoint. One progress line names the step, its
progress and the fit's remaining time (:mod:`training.fit_progress`).
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from service.metadata import MetadataError
from service.pipeline.config import DEFAULT
from training.budget import BudgetError, Plan, Throughput, describe_plan, estimate, plan_budget
from training.calibrate import REPORT_FILE, CalibrationError, calibrate
from training.checkpoint import CHECKPOINT_FILE
from training.demo_objects import DEMO_OBJECTS, SIDECAR_NAME, ObjectSidecar
from training.duration import DurationError, parse_duration
from training.eval.config import EvalConfig
from training.eval.errors import EvaluationError
from training.eval.run import evaluate_split
from training.export import ExportError, export, write_samples, write_validation
from training.fit_progress import FitProgress
from training.fit_render import Machine, render, render_training_set
from training.fit_state import FitState, FitStateError
from training.fit_steps import DATA_DIR, measure_throughput, run_dir, train_phase
from training.loop import TrainingError, interrupt_on_sigterm
from training.mesh import MeshError, load_mesh, save_ply
from training.mesh_units import UnitsError, infer_units
from training.model_card import card_text, read_json
from training.recipe import DEFAULT_RECIPE, Recipe, RecipeError, load_recipe, recipe_from_dict, recipe_to_toml
from training.symmetry_suggest import suggest_symmetry
from training.synth import SynthError, resolve_mesh, symmetries_from_flag

CARD_FILE = "README.md"
RECIPE_FILE = "recipe.toml"
MESH_DIR = "mesh"
MODELS_LINK_DIR = "models"
EVAL_DIR = "eval"
OFF_CENTRE_FRACTION = 0.25
"""A mesh whose box centre is farther than this times its diameter from its origin is reported."""


class FitError(RuntimeError):
    """The fit cannot go on (bad arguments, an output that would overwrite a model)."""


FAILURES: tuple[type[Exception], ...] = (
    FitError, FitStateError, RecipeError, MeshError, UnitsError, SynthError, TrainingError, ExportError,
    CalibrationError, EvaluationError, DurationError, BudgetError, MetadataError,
)  # fmt: skip
"""The errors a fit reports as one sentence (each module's own)."""


@dataclass(frozen=True)
class FitOptions:
    """``patchpose fit``'s arguments (module docstring)."""

    mesh: str
    name: str
    out: Path
    work: Path
    recipe: str = DEFAULT_RECIPE
    budget: str | None = None
    symmetry: str = "auto"
    units_to_mm: float | None = None
    texture: Path | None = None
    resume: bool = False
    obj_id: int = 1
    machine: Machine = field(default_factory=Machine)
    progress: bool = True
    dry_run: bool = False

    def identity(self) -> dict[str, Any]:
        """What a resumed fit must share with the one it continues."""
        return {
            "mesh": self.mesh, "name": self.name, "out": str(self.out.resolve()), "recipe": self.recipe,
            "budget": self.budget, "symmetry": self.symmetry, "units_to_mm": self.units_to_mm,
            "texture": None if self.texture is None else str(self.texture), "obj_id": self.obj_id,
        }  # fmt: skip


def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------ the mesh


def prepare_mesh(opts: FitOptions, mesh_dir: Path) -> dict[str, Any]:
    """Load the mesh as given (textures, unit, symmetry), write it in mm with its sidecar into ``mesh_dir``.

    Returns the summary the card and the later steps read (``path``: the mesh the renders use, the prepared
    PLY, or a demo object's own file when nothing about it was changed).
    """
    path, sidecar = resolve_mesh(opts.mesh)
    given = opts.units_to_mm if opts.units_to_mm is not None else (sidecar.units_to_mm if sidecar else None)
    raw = load_mesh(path, 1.0, opts.texture)
    units = infer_units(raw.diameter_mm(), given)
    mesh = replace(raw, vertices=np.ascontiguousarray(raw.vertices * np.float32(units.to_mm)))
    say(f"{path}: {units.message}")
    v = mesh.vertices.astype(np.float64)
    offset = float(np.linalg.norm((v.min(axis=0) + v.max(axis=0)) / 2))
    if offset > OFF_CENTRE_FRACTION * mesh.diameter_mm():
        say(
            f"note: the mesh's origin is {offset:.0f} mm from its box centre: poses are the origin's, the renders "
            "frame the origin, and symmetry axes pass through it (centre the mesh if that is not meant)"
        )
    suggestion = suggest_symmetry(mesh)
    flag = opts.symmetry
    if flag == "suggested":
        if suggestion.flag is None:
            raise FitError(f"--symmetry suggested: {suggestion.message}")
        flag = suggestion.flag
    discrete, continuous = symmetries_from_flag(flag, sidecar)
    kind = "continuous" if continuous else ("discrete" if discrete else "none")
    applied = f"{kind} (--symmetry {flag})" if flag not in ("auto", "none") else (
        f"{kind} (from {SIDECAR_NAME})" if sidecar and kind != "none" else "none"
    )  # fmt: skip
    say(f"symmetry: {suggestion.message}; applied: {applied}")
    mesh_dir.mkdir(parents=True, exist_ok=True)
    out = mesh_dir / f"obj_{opts.obj_id:06d}.ply"
    save_ply(mesh, out)
    sidecar_out = ObjectSidecar(
        opts.name, opts.obj_id, out.name, 1.0, continuous,
        tuple(tuple(float(x) for x in np.asarray(S).reshape(16)) for S in discrete),
    )  # fmt: skip
    sidecar_out.write(mesh_dir)
    as_is = opts.mesh in DEMO_OBJECTS and opts.texture is None and opts.units_to_mm is None and flag == "auto"
    return {
        # a demo object renders from its own file: the test pool's occluders are the *other* demo objects
        "path": str(path.resolve() if as_is else out.resolve()),
        "file": out.name,
        "source": str(path),
        "units": units.message,
        "diameter_mm": mesh.diameter_mm(),
        "extents_mm": [float(e) for e in np.ptp(v, axis=0)],
        "textured": mesh.textured,
        "symmetry": applied,
        "suggestion": suggestion.message,
    }


# ------------------------------------------------------------------------------------------ the steps


@dataclass(frozen=True)
class Step:
    """One resumable unit of the fit: its state name, its label, its estimated seconds and what it does.

    ``run`` gets ``advance(fraction, label)`` to report its progress.
    """

    name: str
    label: str
    estimate_s: float
    run: Callable[[Callable[[float, str], None]], None]


def quiet(run: Callable[[], object]) -> Callable[[Callable[[float, str], None]], None]:
    """A step's ``run`` from a function that reports no progress of its own."""

    def step(_: Callable[[float, str], None]) -> None:
        run()

    return step


def build_steps(opts: FitOptions, work: Path, plan: Plan, tp: Throughput, mesh: Path, state: FitState) -> list[Step]:
    """The fit's steps in order (module docstring)."""
    r = plan.recipe
    root = work / DATA_DIR
    m = opts.machine
    model_name = opts.out.name
    rs_ = tp.render_s_per_image
    oid = opts.obj_id
    steps: list[Step] = []
    for rs in r.renders:
        steps.append(Step(
            f"render:{rs.name}", f"rendering {rs.name} ({rs.num_images} images)", rs.num_images * rs_,
            quiet(partial(render_training_set, mesh, root, rs, m, oid)),
        ))  # fmt: skip
    val, cal = r.validation, r.calibration
    steps.append(Step(
        "render:val", f"rendering validation ({val.num_images})", val.num_images * rs_,
        quiet(partial(render, mesh, root, "val", val.num_images, (0.0, 0.0), val.seed, "train", m, obj_id=oid)),
    ))  # fmt: skip
    steps.append(Step(
        "render:calib", f"rendering calibration ({cal.num_images})", cal.num_images * rs_,
        quiet(partial(render, mesh, root, "calib", cal.num_images, (0.0, 0.0), cal.seed, "train", m, obj_id=oid)),
    ))  # fmt: skip
    for t in r.tests:
        steps.append(Step(
            f"render:test:{t.name}", f"rendering test {t.name} ({t.num_images})", t.num_images * rs_,
            quiet(partial(
                render, mesh, root, f"test_{t.name}", t.num_images, t.occlusion, t.seed, "test", m, depth=t.depth,
                obj_id=oid,
            )),
        ))  # fmt: skip
    est = plan.estimate
    n = len(r.phases)
    for k, p in enumerate(r.phases):

        def run_phase(advance: Callable[[float, str], None], k: int = k, it: int = p.iterations) -> None:
            label = f"phase {k + 1}/{n}"
            train_phase(
                work, r, k, model_name, m, opts.obj_id,
                on_step=lambda i: advance(i / it, f"{label}: iteration {i}/{it}"),
            )  # fmt: skip

        steps.append(
            Step(f"train:{k + 1}", f"phase {k + 1}/{n}: {p.iterations} iterations", est.phases_s[k], run_phase)
        )
    last_ckpt = run_dir(work, n - 1) / CHECKPOINT_FILE

    def run_export(_: Callable[[float, str], None]) -> None:
        export(last_ckpt, opts.out)
        samples = [(root, f"test_{t.name}", min(3 if i == 0 else 1, t.num_images)) for i, t in enumerate(r.tests[:2])]
        if samples:
            write_samples(opts.out, opts.obj_id, samples)
        (opts.out / RECIPE_FILE).write_text(recipe_to_toml(r))

    steps.append(Step("export", "exporting to ONNX", 10.0, run_export))

    def run_calibrate(_: Callable[[float, str], None]) -> None:
        try:
            calibrate(opts.out, root, "calib", cal.distance_mm, progress=False)
        except CalibrationError as exc:  # the service runs an uncalibrated model without the rescaled pass
            state.notes["calibrate"] = str(exc)
            say(f"not calibrated: {exc}; the model is evaluated and served without the rescaled pass")

    steps.append(Step("calibrate", f"calibrating on {cal.num_images} renders", est.calibrate_s, run_calibrate))
    models_link = work / MODELS_LINK_DIR
    for t in r.tests:

        def run_eval(_: Callable[[float, str], None], t: Any = t) -> None:
            models_link.mkdir(parents=True, exist_ok=True)
            link = models_link / model_name
            if not link.is_symlink():
                link.symlink_to(opts.out.resolve())
            config = EvalConfig(
                split=f"test_{t.name}", objects=(model_name,), pipeline=DEFAULT, vsd=t.depth, progress=False
            )
            evaluate_split(root, models_link, work / EVAL_DIR / t.name, config)

        steps.append(Step(
            f"eval:{t.name}", f"evaluating {t.name} ({t.num_images})", t.num_images * tp.eval_s_per_image, run_eval
        ))  # fmt: skip
    return steps


def write_card(opts: FitOptions, work: Path, state: FitState, plan: Plan, command: str) -> Path:
    """``validation.json`` and the model card of the fit (:mod:`training.model_card`)."""
    r = plan.recipe
    root = work / DATA_DIR
    reports = [(t.name, work / EVAL_DIR / t.name, root, f"test_{t.name}") for t in r.tests]
    if reports:
        write_validation(opts.out, reports)
    evaluations = []
    for t in r.tests:
        metrics = read_json(work / EVAL_DIR / t.name / "metrics.json")
        if metrics is not None:
            evaluations.append((t.name, f"{DATA_DIR}/test_{t.name}", metrics["objects"][opts.out.name]["summary"]))
    if state.mesh is None:
        raise FitError(f"{state.path} has no prepared mesh: remove {work} and start again")
    text = card_text(
        opts.out.name,
        r,
        plan.scale,
        state.mesh,
        read_json(opts.out / REPORT_FILE),
        evaluations,
        state.done,
        command,
        state.notes.get("calibrate"),
    )
    path = opts.out / CARD_FILE
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------------------ the fit


def plan_from_state(raw: dict[str, Any]) -> tuple[Plan, Throughput]:
    recipe = recipe_from_dict(raw["recipe"], "fit_state.json plan")
    tp = Throughput(**raw["throughput"])
    full = recipe_from_dict(raw["full_recipe"], "fit_state.json plan")
    return Plan(recipe, raw["scale"], estimate(recipe, tp), estimate(full, tp), raw["budget_s"]), tp


def check_out(opts: FitOptions, state: FitState) -> None:
    """Refuse to write into an existing directory this fit did not create."""
    if state.done or not opts.out.exists() or not any(opts.out.iterdir()):
        return
    raise FitError(f"--out {opts.out} exists and is not empty: choose another --out, or remove it")


def measured_plan(opts: FitOptions, recipe: Recipe, mesh: Path, work: Path) -> tuple[Plan, Throughput]:
    """Measure this machine and scale ``recipe`` to the budget of ``opts``."""
    budget_s = parse_duration(opts.budget or recipe.default_budget)
    say("measuring this machine (a few renders and iterations) ...")
    tp = measure_throughput(mesh, work, recipe, opts.machine, opts.obj_id)
    return plan_budget(recipe, tp, budget_s), tp


def dry_run(opts: FitOptions, recipe: Recipe) -> Path:
    """Prepare the mesh, measure, print the plan and stop (``--dry-run``: nothing recorded, nothing trained)."""
    scratch = opts.work / "dry_run"
    mesh = Path(prepare_mesh(opts, scratch / MESH_DIR)["path"])
    plan, tp = measured_plan(opts, recipe, mesh, scratch)
    for line in describe_plan(plan, tp, opts.out.name):
        say(line)
    shutil.rmtree(scratch)
    return opts.out


def fit(opts: FitOptions, command: str = "") -> Path:
    """Run (or resume) the fit of ``opts`` (module docstring); returns the model directory."""
    work = opts.work
    recipe = load_recipe(opts.recipe)  # a broken recipe stops the fit before anything is done
    parse_duration(opts.budget or recipe.default_budget)
    if opts.dry_run:
        return dry_run(opts, recipe)
    state = FitState.open(work, opts.identity(), opts.resume)
    check_out(opts, state)
    if state.mesh is None:
        state.mesh = prepare_mesh(opts, work / MESH_DIR)
        state.save()
    mesh = Path(state.mesh["path"])
    if state.plan is None:
        plan, tp = measured_plan(opts, recipe, mesh, work)
        state.plan = {
            "recipe": plan.recipe.to_dict(), "full_recipe": recipe.to_dict(), "scale": plan.scale,
            "budget_s": plan.budget_s, "throughput": {
                "render_s_per_image": tp.render_s_per_image, "train_s_per_iteration": dict(tp.train_s_per_iteration),
            },
        }  # fmt: skip
        state.save()
    plan, tp = plan_from_state(state.plan)
    for line in describe_plan(plan, tp, opts.out.name):
        say(line)
    steps = build_steps(opts, work, plan, tp, mesh, state)
    tty = sys.stderr.isatty()
    progress = FitProgress({s.name: s.estimate_s for s in steps}, opts.progress, 1.0 if tty else 30.0)
    try:
        for step in steps:
            if state.is_done(step.name):
                progress.skip(step.name)
                continue
            progress.start(step.name, step.label)
            t0 = time.perf_counter()
            step.run(progress.advance)
            progress.finish()
            state.mark(step.name, time.perf_counter() - t0)
        card = write_card(opts, work, state, plan, command)
    finally:
        progress.close()
    say(f"wrote {opts.out} ({card.name}: the model card); serve it with: patchpose serve --models {opts.out.parent}")
    return opts.out


# ------------------------------------------------------------------------------------------ CLI


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose fit", description=__doc__.splitlines()[0])
    p.add_argument("--mesh", required=True, help="mesh file (PLY with vertex colours, OBJ + MTL, GLB) or a demo name")
    p.add_argument("--name", required=True, help="model name (the --out directory's name)")
    p.add_argument("--recipe", default=DEFAULT_RECIPE, help="a recipe of training/recipes/ or a .toml file")
    p.add_argument("--budget", default=None, help="wall time, e.g. 2h, 30m, or 'full' (default: the recipe's)")
    p.add_argument(
        "--symmetry", default="auto",
        help="auto (a demo object's sidecar, else none), suggested (the one printed), none, continuous[-x|y|z], "
        "discrete-x|y|z:N",
    )  # fmt: skip
    p.add_argument("--units-to-mm", type=float, default=None, help="mesh units -> mm (default: judged from its size)")
    p.add_argument("--texture", type=Path, default=None, help="texture image for the mesh's UVs (replaces its own)")
    p.add_argument("--out", type=Path, default=None, help="model directory (default models/NAME)")
    p.add_argument("--work", type=Path, default=None, help="renders, runs and state (default runs/fit_NAME)")
    p.add_argument("--resume", action="store_true", help="continue the fit in --work where it stopped")
    p.add_argument(
        "--obj-id",
        type=int,
        default=None,
        help="BOP object id of the renders and the model (default: sidecar's, else 1)",
    )
    p.add_argument("--render-workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--workers", type=int, default=Machine.workers, help="DataLoader worker processes")
    p.add_argument("--threads", type=int, default=Machine.threads, help="torch threads")
    p.add_argument("--dry-run", action="store_true", help="measure, print what the budget means, and stop")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(list(argv))


def options_from_args(args: argparse.Namespace) -> FitOptions:
    out = args.out if args.out is not None else Path("models") / args.name
    if out.name != args.name:
        raise FitError(f"--out {out} would name the model {out.name!r}, not --name {args.name!r}: make them agree")
    _, sidecar = resolve_mesh(args.mesh)
    obj_id = args.obj_id if args.obj_id is not None else (sidecar.obj_id if sidecar else 1)
    return FitOptions(
        mesh=args.mesh, name=args.name, out=out, work=args.work or Path("runs") / f"fit_{args.name}",
        recipe=args.recipe, budget=args.budget, symmetry=args.symmetry, units_to_mm=args.units_to_mm,
        texture=args.texture, resume=args.resume, obj_id=obj_id,
        machine=Machine(args.render_workers, args.workers, args.threads), progress=not args.no_progress,
        dry_run=args.dry_run,
    )  # fmt: skip


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    interrupt_on_sigterm()
    command = shlex.join(["patchpose", "fit", *(a for a in argv if a not in ("--resume", "--dry-run"))])
    try:
        fit(options_from_args(args), command)
    except FAILURES as exc:
        print(f"patchpose fit: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("patchpose fit: interrupted; run the same command with --resume to go on", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
