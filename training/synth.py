"""``patchpose synth``: render a synthetic BOP dataset of one object.

Example::

    patchpose synth --mesh training/assets/objects/duck/duck.ply --out data/duck --split train \\
        --num-images 1000 --occlusion 0.2-0.6 --seed 0

``--mesh`` also takes a demo object's name (``box``, ``duck``, ``can``). An ``object.json`` sidecar
next to the mesh (see ``training.demo_objects``) supplies the obj id, units and symmetries unless
flags override them. Image ``i`` is made from its own generator seeded by ``(seed, i)`` and PNG
encoding is deterministic, so a seed gives the same bytes whatever ``--workers`` is.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import re
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from training.augment_image import NO_AUGMENT, AugmentConfig
from training.backgrounds import AppearancePool
from training.bop import BopWriter, Frame, FrameAnnotation, ObjectInfo, instance_from_masks
from training.demo_objects import DEMO_OBJECTS, SIDECAR_NAME, ObjectSidecar, demo_mesh_path
from training.mesh import Mesh, MeshError, load_mesh, save_ply
from training.occluders import occluder_meshes
from training.scenes import LINEMOD_INTRINSICS, SceneConfig, SceneSynthesizer

DEPTH_SCALE = 0.1  # depth PNG value * 0.1 = mm


class SynthError(ValueError):
    """Invalid ``patchpose synth`` arguments or an output directory that would be overwritten."""


@dataclass(frozen=True)
class SynthJob:
    """Everything a worker needs to make images (picklable).

    Attributes:
        mesh_path, units_to_mm: the target mesh and its unit factor to mm.
        obj_id: BOP object id of the target.
        scene: scene configuration.
        occluder_paths: extra occluder meshes (mm) added to the pool's procedural ones.
        out, split: BOP root and split folder.
        seed: dataset seed; image ``i`` uses ``np.random.default_rng([seed, i])``.
        images_per_scene, first_scene: image ``i`` goes to scene ``first_scene + i // images_per_scene``.
        rgb_ext, png_compression: image format.
        texture: an image replacing the texture the mesh names (``--texture``), or ``None``.
    """

    mesh_path: Path
    units_to_mm: float
    obj_id: int
    scene: SceneConfig
    occluder_paths: tuple[Path, ...]
    out: Path
    split: str
    seed: int
    images_per_scene: int
    first_scene: int
    rgb_ext: str
    png_compression: int
    texture: Path | None = None

    def frame_ids(self, index: int) -> tuple[int, int]:
        """``(scene_id, im_id)`` of image ``index``."""
        return self.first_scene + index // self.images_per_scene, index % self.images_per_scene


_RANGE = re.compile(r"^\s*(-?\d+(?:\.\d*)?|-?\.\d+)\s*(?:-\s*(-?\d+(?:\.\d*)?|-?\.\d+)\s*)?$")


def parse_range(text: str) -> tuple[float, float]:
    """``"LO-HI"`` (e.g. ``0.2-0.6``, ``-90-90``) or one number -> ``(lo, hi)``.

    Raises:
        argparse.ArgumentTypeError: not a range, or LO > HI.
    """
    m = _RANGE.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(f"expected LO-HI, got {text!r}")
    lo = float(m.group(1))
    hi = float(m.group(2)) if m.group(2) is not None else lo
    if lo > hi:
        raise argparse.ArgumentTypeError(f"expected LO <= HI, got {text!r}")
    return lo, hi


def symmetries_from_flag(
    flag: str, sidecar: ObjectSidecar | None
) -> tuple[tuple[NDArray[np.float64], ...], tuple[dict[str, list[float]], ...]]:
    """``(discrete, continuous)`` symmetries from ``--symmetry``.

    ``auto`` (the sidecar's, else none), ``none``, ``continuous`` (= ``continuous-z``),
    ``continuous-x|y|z`` (about that model axis through the origin), ``discrete-x|y|z:N`` (N-fold).
    """
    axes = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}
    if flag == "auto":
        if sidecar is None:
            return (), ()
        discrete = tuple(np.asarray(s, dtype=np.float64).reshape(4, 4) for s in sidecar.symmetries_discrete)
        return discrete, sidecar.symmetries_continuous
    if flag == "none":
        return (), ()
    if flag == "continuous":
        flag = "continuous-z"
    if flag.startswith("continuous-") and flag[-1] in axes:
        return (), ({"axis": axes[flag[-1]], "offset": [0.0, 0.0, 0.0]},)
    if flag.startswith("discrete-") and ":" in flag:
        axis_name, n_text = flag[len("discrete-") :].split(":", 1)
        if axis_name in axes and n_text.isdigit() and int(n_text) >= 2:
            n = int(n_text)
            out = []
            for k in range(1, n):
                a = 2 * np.pi * k / n
                kx = np.array(axes[axis_name])
                Kx = np.array([[0, -kx[2], kx[1]], [kx[2], 0, -kx[0]], [-kx[1], kx[0], 0]])
                S = np.eye(4)
                S[:3, :3] = np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx
                out.append(S)
            return tuple(out), ()
    raise SynthError(f"--symmetry: expected auto, none, continuous[-x|y|z] or discrete-x|y|z:N, got {flag!r}")


def object_info(mesh: Mesh, obj_id: int, symmetry_flag: str, sidecar: ObjectSidecar | None) -> ObjectInfo:
    """``models_info.json`` entry of ``mesh``: diameter (``service.geometry.diameter``), extents, symmetries."""
    v = mesh.vertices.astype(np.float64)
    discrete, continuous = symmetries_from_flag(symmetry_flag, sidecar)
    return ObjectInfo(obj_id, mesh.diameter_mm(), v.min(axis=0), np.ptp(v, axis=0), discrete, continuous)


def resolve_mesh(mesh_arg: str) -> tuple[Path, ObjectSidecar | None]:
    """The mesh path for ``--mesh`` (a file or a demo object's name) and its sidecar, if any."""
    path = demo_mesh_path(mesh_arg) if mesh_arg in DEMO_OBJECTS else Path(mesh_arg)
    if not path.is_file():
        raise SynthError(f"--mesh: no file {path} (and not a demo object: {sorted(DEMO_OBJECTS)})")
    sidecar_path = path.parent / SIDECAR_NAME
    if sidecar_path.is_file():
        sidecar = ObjectSidecar.read(sidecar_path)
        if sidecar.mesh == path.name:
            return path, sidecar
    return path, None


def default_occluder_paths(split_pool: str, target: Path) -> tuple[Path, ...]:
    """Occluder meshes added to the test pool: the demo objects other than the target (never in training)."""
    if split_pool != "test":
        return ()
    others = [demo_mesh_path(n) for n in DEMO_OBJECTS]
    return tuple(p for p in others if p.resolve() != target.resolve())


# ----------------------------------------------------------------------------------------- workers

_WORKER: tuple[SynthJob, SceneSynthesizer, BopWriter] | None = None


def _init_worker(job: SynthJob, single_threaded_gl: bool) -> None:
    global _WORKER
    if single_threaded_gl:
        os.environ.setdefault("LP_NUM_THREADS", "1")
    pool = AppearancePool.load(job.scene.pool)
    occluders = occluder_meshes(pool, job.occluder_paths)
    target = load_mesh(job.mesh_path, job.units_to_mm, job.texture)
    synthesizer = SceneSynthesizer(job.scene, target, occluders, pool)
    writer = BopWriter(job.out, job.split, rgb_ext=job.rgb_ext, png_compression=job.png_compression)
    _WORKER = (job, synthesizer, writer)


def _make_image(index: int) -> FrameAnnotation:
    if _WORKER is None:
        raise RuntimeError("worker not initialised")
    job, synthesizer, writer = _WORKER
    rng = np.random.default_rng([job.seed, index])
    sample = synthesizer.sample(rng)
    scene_id, im_id = job.frame_ids(index)
    writer.write_images(
        scene_id,
        im_id,
        sample.rgb,
        [sample.mask],
        [sample.mask_visib],
        depth_mm=sample.depth_mm,
        depth_scale=DEPTH_SCALE,
    )
    inst, n_all, n_vis = instance_from_masks(job.obj_id, sample.R_m2c, sample.t_m2c, sample.mask, sample.mask_visib)
    frame = Frame(scene_id=scene_id, im_id=im_id, K=sample.K, instances=(inst,))
    return FrameAnnotation(frame, (n_all,), (n_vis,), depth_scale=DEPTH_SCALE)


def generate(job: SynthJob, num_images: int, workers: int, progress: bool = True) -> list[FrameAnnotation]:
    """Render ``num_images`` images of ``job`` with ``workers`` processes, writing images and scene JSONs."""
    writer = BopWriter(job.out, job.split, rgb_ext=job.rgb_ext, png_compression=job.png_compression)
    results: list[FrameAnnotation] = []
    pending: list[FrameAnnotation] = []

    def flush() -> None:
        if pending:
            writer.write_scene(pending[0].frame.scene_id, pending)
            pending.clear()

    def consume(stream: Iterator[FrameAnnotation]) -> None:
        for ann in tqdm(stream, total=num_images, desc="synth", unit="img", disable=not progress):
            if pending and pending[0].frame.scene_id != ann.frame.scene_id:
                flush()
            pending.append(ann)
            results.append(ann)
        flush()

    if workers <= 1:
        _init_worker(job, single_threaded_gl=False)
        try:
            consume(_make_image(i) for i in range(num_images))
        finally:
            _release_worker()
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(job, True)) as pool:
            consume(pool.imap(_make_image, range(num_images), chunksize=4))
    return results


def _release_worker() -> None:
    global _WORKER
    if _WORKER is not None:
        _WORKER[1].release()
        _WORKER = None


# --------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    fx, fy, cx, cy = LINEMOD_INTRINSICS
    p = argparse.ArgumentParser(prog="patchpose synth", description="Render a synthetic BOP dataset of one object.")
    p.add_argument("--mesh", required=True, help="mesh file (PLY/OBJ/GLB) or demo object name: box, duck, can")
    p.add_argument("--out", required=True, type=Path, help="BOP dataset root")
    p.add_argument("--split", default="train", help="split folder (train, test, ...)")
    p.add_argument("--num-images", type=int, required=True)
    p.add_argument("--occlusion", type=parse_range, default=(0.0, 0.0), help="occluded fraction LO-HI, 0-0 = none")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--obj-id", type=int, default=None, help="BOP obj id (default: sidecar's, else 1)")
    p.add_argument("--units-to-mm", type=float, default=None, help="mesh units -> mm (default: sidecar's, else 1)")
    p.add_argument("--texture", type=Path, default=None, help="texture image for the mesh's UVs (replaces its own)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fx", type=float, default=fx)
    p.add_argument("--fy", type=float, default=fy)
    p.add_argument("--cx", type=float, default=cx)
    p.add_argument("--cy", type=float, default=cy)
    p.add_argument("--distance", type=parse_range, default=(600.0, 1000.0), help="|t_m2c| range MIN-MAX mm")
    p.add_argument("--elevation", type=parse_range, default=(-90.0, 90.0), help="view elevation MIN-MAX deg")
    p.add_argument("--margin", type=float, default=0.1, help="border margin of the object centre, fraction")
    p.add_argument("--pool", choices=("train", "test"), default=None, help="appearance/occluder pool (default: split)")
    p.add_argument("--occluders", choices=("shapes", "objects", "both"), default="both")
    p.add_argument("--occluder-mesh", type=Path, action="append", default=[], help="extra occluder mesh (mm)")
    p.add_argument("--max-occluders", type=int, default=2)
    p.add_argument("--max-distractors", type=int, default=2)
    p.add_argument("--symmetry", default="auto", help="auto|none|continuous[-x|y|z]|discrete-x|y|z:N")
    p.add_argument("--no-augment", action="store_true", help="no HSV jitter, noise or blur")
    p.add_argument("--depth", action="store_true", help="also write depth/ (uint16, depth_scale 0.1 mm)")
    p.add_argument("--rgb-format", choices=("png", "jpg"), default="png")
    p.add_argument("--png-compression", type=int, default=1, choices=range(10), metavar="0-9")
    p.add_argument("--images-per-scene", type=int, default=1000)
    p.add_argument("--first-scene", type=int, default=0)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--overwrite", action="store_true", help="allow writing into existing scene folders")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def job_from_args(args: argparse.Namespace) -> tuple[SynthJob, Mesh, ObjectSidecar | None]:
    mesh_path, sidecar = resolve_mesh(args.mesh)
    units = args.units_to_mm if args.units_to_mm is not None else (sidecar.units_to_mm if sidecar else 1.0)
    obj_id = args.obj_id if args.obj_id is not None else (sidecar.obj_id if sidecar else 1)
    if args.num_images < 1 or args.images_per_scene < 1:
        raise SynthError("--num-images and --images-per-scene must be >= 1")
    if not 0.0 <= args.occlusion[0] <= args.occlusion[1] < 1.0:
        raise SynthError(f"--occlusion must lie in [0, 1), got {args.occlusion}")
    if args.distance[0] <= 0:
        raise SynthError(f"--distance must be positive, got {args.distance}")
    pool: Literal["train", "test"] = args.pool or ("test" if args.split == "test" else "train")
    occ_paths = default_occluder_paths(pool, mesh_path) + tuple(args.occluder_mesh)
    scene = SceneConfig(
        width=args.width,
        height=args.height,
        intrinsics=(args.fx, args.fy, args.cx, args.cy),
        distance_mm=args.distance,
        elevation_deg=args.elevation,
        margin_frac=args.margin,
        occlusion=args.occlusion,
        occluders=args.occluders,
        pool=pool,
        max_occluders=args.max_occluders,
        max_distractors=args.max_distractors,
        with_depth=args.depth,
        augment=NO_AUGMENT if args.no_augment else AugmentConfig(),
    )
    job = SynthJob(
        mesh_path=mesh_path,
        units_to_mm=units,
        obj_id=obj_id,
        scene=scene,
        occluder_paths=occ_paths,
        out=args.out,
        split=args.split,
        seed=args.seed,
        images_per_scene=args.images_per_scene,
        first_scene=args.first_scene,
        rgb_ext="." + args.rgb_format,
        png_compression=args.png_compression,
        texture=args.texture,
    )
    return job, load_mesh(mesh_path, units, args.texture), sidecar


def write_model(job: SynthJob, mesh: Mesh, info: ObjectInfo) -> None:
    """Add ``info`` to ``models/models_info.json`` and write the target as ``models/obj_XXXXXX.ply``."""
    writer = BopWriter(job.out, job.split)
    writer.write_models_info({job.obj_id: info})
    save_ply(mesh, writer.model_path(job.obj_id))


def prepare(args: argparse.Namespace) -> SynthJob:
    """Check parsed ``patchpose synth`` arguments and the output folder, write the model files; the job to run.

    Raises:
        SynthError, MeshError: bad arguments, an unusable mesh, or scene folders that exist.
    """
    job, mesh, sidecar = job_from_args(args)
    if not args.overwrite:
        check_free(job, args.num_images)
    write_model(job, mesh, object_info(mesh, job.obj_id, args.symmetry, sidecar))
    return job


def check_free(job: SynthJob, num_images: int) -> None:
    """Refuse to write into scene folders that already exist."""
    last_scene = job.frame_ids(num_images - 1)[0]
    writer = BopWriter(job.out, job.split)
    taken = [s for s in range(job.first_scene, last_scene + 1) if writer.scene_dir(s).exists()]
    if taken:
        raise SynthError(
            f"scene folders {[f'{s:06d}' for s in taken]} exist under {job.out / job.split}; "
            "use --first-scene, another --out, or --overwrite"
        )


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    try:
        job = prepare(args)
    except (SynthError, MeshError) as exc:
        print(f"patchpose synth: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    generate(job, args.num_images, max(1, args.workers), progress=not args.quiet)
    seconds = time.perf_counter() - start
    print(
        f"wrote {args.num_images} images of obj {job.obj_id} to {job.out / job.split} "
        f"in {seconds:.1f} s ({args.num_images / seconds:.2f} img/s, {args.workers} workers)"
    )
    return 0


__all__ = [
    "SynthJob",
    "build_parser",
    "generate",
    "main",
    "object_info",
    "parse_range",
    "prepare",
    "symmetries_from_flag",
]
