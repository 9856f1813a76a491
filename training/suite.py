"""``patchpose suite``: the fixed, versioned occlusion benchmark, rendered by :mod:`training.synth`.

For each demo object (``box``, ``duck``, ``can``), each occluder kind and each occlusion bin, one split of
``--images-per-bin`` images on real-photo backgrounds of the **test** pool, so backgrounds, occluder
shapes and occluder objects are never seen in training:

* ``shapes``: random geometric shapes of the test families (blob, star, cross), textured with test-pool
  photos, painted over the object; more shapes painted into the background as clutter;
* ``objects``: 3D objects rendered in front of the object (the test pool's photo-textured primitives and
  the other demo objects), more of them behind it as clutter;

* bins :data:`SUITE_BINS`, the occlusion bins of :data:`training.eval.stats.OCCLUSION_BINS` up to 80 %:
  ``0`` (no occluder at all), ``0-20``, ``20-40``, ``40-60``, ``60-80``. The occluded fraction
  ``1 - visib_fract`` of every image lies inside its bin (:func:`occlusion_range`), so
  ``patchpose eval`` files a whole split under one bin of its breakdown.

Layout: ``OUT/<object>/`` is a BOP root (``models/`` and one split ``test_<kind>_<bin>`` per kind and bin,
e.g. ``test_shapes_20-40``); ``OUT/suite.json`` (written last, so it exists only for a complete suite)
records the version, objects, kinds, bins, scene, seeds, counts, the achieved ``visib_fract`` per split,
the equivalent ``patchpose synth`` command of each split and the exact command that made the suite.

Seeds: split (object, kind, bin) uses :func:`split_seed`, ``SEED_BASE + 10_000 * (SUITE_VERSION - 1) +
100 * obj_id + 10 * kind index + bin index`` (e.g. 50_102 for box, shapes, 20-40 in version 1): fixed
by the version, unique, and never one of the seeds of the training and old test sets
(:data:`RESERVED_SEEDS`). As synth's, the bytes depend on the seeds only, not on ``--workers``.

``--depth`` also writes every split's ``depth/`` (synth's ``--depth``, what BOP 2019's VSD needs); the colour
images, masks and annotations are the same bytes with or without it, so it is no new version.

Example (the version 1 suite, ~3000 images)::

    patchpose suite --out data/suite_v1 --workers 2 --depth
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training import synth
from training.demo_objects import DEMO_OBJECTS
from training.eval.stats import OCCLUSION_BINS, OcclusionBin
from training.mesh import MeshError
from training.scenes import LINEMOD_INTRINSICS

SUITE_VERSION = 1
"""Bump when anything that changes the suite's images changes (bins, kinds, scene, seeds, the renderer)."""
SEED_BASE = 50_000
RESERVED_SEEDS = frozenset({10, 11, 12, 1000, 2000})
"""Seeds of the training, validation and old test sets (README): the suite never uses them."""
MANIFEST_FILE = "suite.json"
DEFAULT_OBJECTS = ("box", "duck", "can")
KINDS: dict[str, str] = {
    "shapes": "random geometric shapes of the test families painted over the object, shape clutter",
    "objects": "3D objects in front of the object (test primitives, the other demo objects), object clutter",
}
"""Occluder kinds, in seed order; the key is also synth's ``--occluders`` value."""
SUITE_BINS: dict[str, OcclusionBin] = {b.name.removesuffix(" %"): b for b in OCCLUSION_BINS[:5]}
"""Bins by short name (``"0"``, ``"0-20"``, ..., ``"60-80"``), in seed order."""
EDGE = 1e-6
"""Margin inside a bin's occlusion edges (far below one pixel of any silhouette)."""
MAX_OCCLUDERS = 2
MAX_DISTRACTORS = 2


class SuiteError(ValueError):
    """Bad ``patchpose suite`` arguments, an existing suite, or an image outside its bin."""


@dataclass(frozen=True)
class SuiteScene:
    """The camera and scene every split shares (synth options)."""

    width: int = 640
    height: int = 480
    intrinsics: tuple[float, float, float, float] = LINEMOD_INTRINSICS
    distance_mm: tuple[float, float] = (600.0, 1000.0)
    elevation_deg: tuple[float, float] = (-90.0, 90.0)
    margin_frac: float = 0.1
    max_occluders: int = MAX_OCCLUDERS
    max_distractors: int = MAX_DISTRACTORS
    png_compression: int = 1
    images_per_scene: int = 1000
    depth: bool = False
    """Also write ``depth/`` (synth's ``--depth``); the other files do not change."""

    @staticmethod
    def scaled(scale: float, distance_mm: tuple[float, float], depth: bool = False) -> SuiteScene:
        """The default 640x480 LineMOD camera with image size and intrinsics times ``scale`` (previews, tests)."""
        fx, fy, cx, cy = LINEMOD_INTRINSICS
        return SuiteScene(
            width=round(640 * scale),
            height=round(480 * scale),
            intrinsics=(fx * scale, fy * scale, cx * scale, cy * scale),
            distance_mm=distance_mm,
            depth=depth,
        )

    def synth_options(self) -> list[str]:
        fx, fy, cx, cy = self.intrinsics
        values = {
            "--width": self.width,
            "--height": self.height,
            "--fx": fx,
            "--fy": fy,
            "--cx": cx,
            "--cy": cy,
            "--distance": _range(self.distance_mm),
            "--elevation": _range(self.elevation_deg),
            "--margin": self.margin_frac,
            "--max-occluders": self.max_occluders,
            "--max-distractors": self.max_distractors,
            "--png-compression": self.png_compression,
            "--images-per-scene": self.images_per_scene,
        }
        options = [f"{k}={v}" for k, v in values.items()]  # "=": a range may start with "-"
        return [*options, "--depth"] if self.depth else options


@dataclass(frozen=True)
class SuiteSplit:
    """One split of the suite: ``num_images`` images of ``obj`` with ``kind`` occluders in occlusion bin ``bin``."""

    obj: str
    kind: str
    bin: str
    seed: int
    num_images: int

    @property
    def split(self) -> str:
        """The split folder, e.g. ``test_shapes_20-40``."""
        return f"test_{self.kind}_{self.bin}"


def _range(lo_hi: tuple[float, float]) -> str:
    return f"{lo_hi[0]!r}-{lo_hi[1]!r}"


def occlusion_range(b: OcclusionBin) -> tuple[float, float]:
    """Occluded-fraction range ``(lo, hi)`` for synth whose images all fall into bin ``b`` (on ``visib_fract``).

    The unoccluded bin (``max_visib >= 1``) gets ``(0, 0)``: no occluder. Otherwise ``visib_fract`` in
    ``[min_visib, max_visib)`` is an occlusion in ``(1 - max_visib, 1 - min_visib]``, kept :data:`EDGE` inside
    both edges so that rounding never moves an image across one.
    """
    if b.max_visib >= 1.0:
        return 0.0, 0.0
    return 1.0 - b.max_visib + EDGE, 1.0 - b.min_visib - EDGE


def split_seed(obj: str, kind: str, bin_name: str, version: int = SUITE_VERSION) -> int:
    """The recorded seed of split (``obj``, ``kind``, ``bin_name``) in suite ``version`` (module docstring)."""
    obj_id = DEMO_OBJECTS[obj][0]
    if not 0 < obj_id < 100:
        raise SuiteError(f"object {obj!r}: obj id {obj_id} outside 1..99 has no suite seed")
    seed = SEED_BASE + 10_000 * (version - 1) + 100 * obj_id + 10 * list(KINDS).index(kind)
    seed += list(SUITE_BINS).index(bin_name)
    if seed in RESERVED_SEEDS:
        raise SuiteError(f"seed {seed} is reserved for training data")
    return seed


def plan(objects: Sequence[str], kinds: Sequence[str], bins: Sequence[str], images_per_bin: int) -> list[SuiteSplit]:
    """The splits of a suite, object-major, then kind, then bin, in the order given.

    Raises:
        SuiteError: an unknown object, kind or bin, a repeated one, or fewer than one image per bin.
    """
    for what, given, known in (("object", objects, DEMO_OBJECTS), ("kind", kinds, KINDS), ("bin", bins, SUITE_BINS)):
        unknown = [g for g in given if g not in known]
        if unknown or not given:
            raise SuiteError(f"unknown or no {what}s {unknown}; known: {list(known)}")
        if len(set(given)) != len(given):
            raise SuiteError(f"repeated {what}s in {list(given)}")
    if images_per_bin < 1:
        raise SuiteError(f"--images-per-bin must be >= 1, got {images_per_bin}")
    return [SuiteSplit(o, k, b, split_seed(o, k, b), images_per_bin) for o in objects for k in kinds for b in bins]


def synth_argv(s: SuiteSplit, out: Path, scene: SuiteScene, workers: int, quiet: bool) -> list[str]:
    """The ``patchpose synth`` arguments that render split ``s`` under ``out/<object>``."""
    argv = [
        "--mesh",
        s.obj,
        "--out",
        str(out / s.obj),
        "--split",
        s.split,
        "--num-images",
        str(s.num_images),
        "--occlusion",
        _range(occlusion_range(SUITE_BINS[s.bin])),
        "--seed",
        str(s.seed),
        "--pool",
        "test",
        "--occluders",
        s.kind,
        *scene.synth_options(),
        "--workers",
        str(workers),
    ]
    return [*argv, "--quiet"] if quiet else argv


def _visib_stats(anns: Sequence[Any], s: SuiteSplit) -> dict[str, float]:
    """Min, max and mean ``visib_fract`` of a split's annotations; every one must lie in the split's bin."""
    v = np.array([a.frame.instances[0].visib_fract for a in anns], dtype=np.float64)
    b = SUITE_BINS[s.bin]
    outside = [float(x) for x in v if not b.contains(float(x))]
    if outside:
        raise SuiteError(f"{s.obj} {s.split}: visib_fract {outside} outside bin {b.name!r}")
    return {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean())}


def manifest(
    splits: Sequence[SuiteSplit],
    scene: SuiteScene,
    command: str,
    visib: Sequence[dict[str, float]],
    argvs: Sequence[list[str]],
) -> dict[str, Any]:
    """The ``suite.json`` content of a generated suite."""
    objects = list(dict.fromkeys(s.obj for s in splits))
    kinds = list(dict.fromkeys(s.kind for s in splits))
    bins = list(dict.fromkeys(s.bin for s in splits))
    return {
        "suite": "patchpose occlusion benchmark",
        "version": SUITE_VERSION,
        "command": command,
        "objects": {o: {"obj_id": DEMO_OBJECTS[o][0], "root": o} for o in objects},
        "kinds": {k: {"occluders": k, "description": KINDS[k]} for k in kinds},
        "bins": {
            b: {
                "eval_bin": SUITE_BINS[b].name,
                "visib_fract": [SUITE_BINS[b].min_visib, SUITE_BINS[b].max_visib],
                "occlusion": list(occlusion_range(SUITE_BINS[b])),
            }
            for b in bins
        },
        "pool": "test",
        "scene": asdict(scene),
        "seeds": {o: {k: {s.bin: s.seed for s in splits if (s.obj, s.kind) == (o, k)} for k in kinds} for o in objects},
        "counts": {
            o: {k: {s.bin: s.num_images for s in splits if (s.obj, s.kind) == (o, k)} for k in kinds} for o in objects
        },
        "splits": [
            {
                "object": s.obj,
                "kind": s.kind,
                "bin": s.bin,
                "root": s.obj,
                "split": s.split,
                "seed": s.seed,
                "num_images": s.num_images,
                "visib_fract": v,
                "synth_command": shlex.join(["patchpose", "synth", *argv]),
            }
            for s, v, argv in zip(splits, visib, argvs, strict=True)
        ],
    }


def generate_suite(
    out: Path, splits: Sequence[SuiteSplit], scene: SuiteScene, workers: int, quiet: bool, command: str
) -> dict[str, Any]:
    """Render every split with :func:`training.synth.prepare` and :func:`training.synth.generate`, then write
    ``out/suite.json``; returns its content.

    Every split's folder is checked (and the model files written) before any image is rendered.

    Raises:
        SuiteError, training.synth.SynthError: ``out`` already holds a suite or one of the splits.
    """
    out = Path(out)
    if (out / MANIFEST_FILE).exists():
        raise SuiteError(f"{out / MANIFEST_FILE} exists: a suite is already there; use another --out")
    argvs = [synth_argv(s, out, scene, workers, quiet) for s in splits]
    jobs = [synth.prepare(synth.build_parser().parse_args(a)) for a in argvs]
    visib = []
    for s, job in zip(splits, jobs, strict=True):
        start = time.perf_counter()
        anns = synth.generate(job, s.num_images, max(1, workers), progress=not quiet)
        visib.append(_visib_stats(anns, s))
        print(f"{s.obj} {s.split} (seed {s.seed}): {s.num_images} images in {time.perf_counter() - start:.1f} s")
    content = manifest(splits, scene, command, visib, argvs)
    tmp = out / (MANIFEST_FILE + ".tmp")
    tmp.write_text(json.dumps(content, indent=2) + "\n")
    tmp.replace(out / MANIFEST_FILE)
    return content


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="patchpose suite", description=__doc__.splitlines()[0])
    p.add_argument("--objects", nargs="+", default=list(DEFAULT_OBJECTS), help="demo objects (default: all three)")
    p.add_argument("--kinds", nargs="+", default=list(KINDS), help=f"occluder kinds (default: {' '.join(KINDS)})")
    p.add_argument("--bins", nargs="+", default=list(SUITE_BINS), help=f"bins (default: {' '.join(SUITE_BINS)})")
    p.add_argument("--images-per-bin", type=int, default=100)
    p.add_argument("--out", type=Path, default=Path(f"data/suite_v{SUITE_VERSION}"), help="suite root")
    p.add_argument("--scale", type=float, default=1.0, help="image size and intrinsics x SCALE (previews, tests)")
    p.add_argument(
        "--distance", type=synth.parse_range, default=SuiteScene.distance_mm, help="|t_m2c| range MIN-MAX mm"
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--depth", action="store_true", help="also write depth/ (for VSD); the other files are the same")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def resolved_command(args: argparse.Namespace) -> str:
    """The command line that makes this suite, every option explicit."""
    argv = ["patchpose", "suite", "--objects", *args.objects, "--kinds", *args.kinds, "--bins", *args.bins]
    argv += ["--images-per-bin", str(args.images_per_bin), "--out", str(args.out), "--scale", repr(args.scale)]
    argv += ["--distance", _range(args.distance), "--workers", str(args.workers)]
    argv += ["--depth"] if args.depth else []
    return shlex.join([*argv, "--quiet"] if args.quiet else argv)


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    try:
        if args.scale <= 0:
            raise SuiteError(f"--scale must be positive, got {args.scale}")
        splits = plan(args.objects, args.kinds, args.bins, args.images_per_bin)
        scene = SuiteScene.scaled(args.scale, args.distance, args.depth)
        start = time.perf_counter()
        generate_suite(args.out, splits, scene, args.workers, args.quiet, resolved_command(args))
    except (SuiteError, synth.SynthError, MeshError) as exc:
        print(f"patchpose suite: {exc}", file=sys.stderr)
        return 2
    n = sum(s.num_images for s in splits)
    print(f"wrote {len(splits)} splits, {n} images, to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


__all__ = [
    "KINDS",
    "RESERVED_SEEDS",
    "SUITE_BINS",
    "SUITE_VERSION",
    "SuiteError",
    "SuiteScene",
    "SuiteSplit",
    "generate_suite",
    "main",
    "manifest",
    "occlusion_range",
    "plan",
    "split_seed",
    "synth_argv",
]
