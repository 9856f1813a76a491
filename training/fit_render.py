"""The renders of ``patchpose fit``: one ``patchpose synth`` split per call, in a process of its own.

:func:`render` runs :func:`training.synth.prepare` and :func:`training.synth.generate` in a freshly spawned
process, so that the fit's own process never holds an OpenGL (EGL) context: a DataLoader worker forked
later from a process with one can hang in the GL driver's threads. Errors of the renders (a bad mesh, a
taken folder) come back as the same exceptions.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from training.recipe import RenderSet
from training.synth import build_parser, generate, prepare


@dataclass(frozen=True)
class Machine:
    """How the fit uses this machine: render worker processes, DataLoader workers, torch threads."""

    render_workers: int = os.cpu_count() or 1
    workers: int = 1
    threads: int = 1  # training.loop.TrainConfig.threads


def _render_here(argv: list[str], num_images: int, workers: int) -> float:
    job = prepare(build_parser().parse_args(argv))
    start = time.perf_counter()
    generate(job, num_images, workers, progress=False)
    return time.perf_counter() - start


def render(
    mesh: Path,
    root: Path,
    split: str,
    num_images: int,
    occlusion: tuple[float, float],
    seed: int,
    pool: str,
    machine: Machine,
    first_scene: int = 0,
    distance_mm: tuple[float, float] | None = None,
    depth: bool = False,
    obj_id: int = 1,
) -> float:
    """Render ``num_images`` into ``root/split`` afresh (an interrupted earlier attempt is removed first).

    Returns the seconds :func:`training.synth.generate` took (the renderer's start-up included, not the process's).
    """
    if (Path(root) / split).exists():
        shutil.rmtree(Path(root) / split)
    argv = [
        "--mesh", str(mesh), "--out", str(root), "--split", split, "--num-images", str(num_images),
        "--occlusion", f"{occlusion[0]}-{occlusion[1]}", "--seed", str(seed), "--pool", pool,
        "--first-scene", str(first_scene), "--obj-id", str(obj_id), "--quiet",
    ]  # fmt: skip
    if distance_mm is not None:
        argv += ["--distance", f"{distance_mm[0]}-{distance_mm[1]}"]
    if depth:
        argv.append("--depth")
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as isolated:
        return isolated.submit(_render_here, argv, num_images, max(1, machine.render_workers)).result()


def render_split(name: str) -> str:
    """The split a training render set is rendered into."""
    return f"r_{name}"


def render_training_set(mesh: Path, root: Path, rs: RenderSet, machine: Machine, obj_id: int) -> None:
    """Render the training set ``rs`` into ``root/r_<name>`` at its scenes, distances and occlusion."""
    render(
        mesh, root, render_split(rs.name), rs.num_images, rs.occlusion, rs.seed, "train", machine,
        first_scene=rs.first_scene, distance_mm=rs.distance_mm, obj_id=obj_id,
    )  # fmt: skip
