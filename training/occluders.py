"""Occluders: 2D geometric shapes painted over the image and 3D objects rendered in front of the target.

Shape families are split by pool so a test set can hold occluder shapes never seen in training.
Every shape is star-shaped about its centre, so scaling it about the centre nests the results and
the occluded fraction of a target grows monotonically with the scale (which placement bisects on).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
import trimesh
from numpy.typing import NDArray

from training.backgrounds import AppearancePool, PoolError
from training.mesh import Mesh, load_mesh, mesh_from_arrays

SHAPE_POOLS: dict[str, tuple[str, ...]] = {
    "train": ("polygon", "ellipse", "bar"),
    "test": ("blob", "star", "cross"),
}
OBJECT_POOLS: dict[str, tuple[str, ...]] = {
    "train": ("box", "cylinder", "cone"),
    "test": ("sphere_blob", "torus", "capsule"),
}
N_OCCLUDER_MESHES = 6


def _polygon(rng: np.random.Generator) -> NDArray[np.float64]:
    n = int(rng.integers(3, 9))
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(0.5, 1.0, n)
    return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)


def _ellipse(rng: np.random.Generator) -> NDArray[np.float64]:
    a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    return np.stack([np.cos(a), rng.uniform(0.3, 1.0) * np.sin(a)], axis=1)


def _bar(rng: np.random.Generator) -> NDArray[np.float64]:
    w = rng.uniform(0.15, 0.45)
    return np.array([[-1.0, -w], [1.0, -w], [1.0, w], [-1.0, w]])


def _blob(rng: np.random.Generator) -> NDArray[np.float64]:
    a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    r = np.ones_like(a)
    for k in range(2, 6):
        r += rng.uniform(-0.25, 0.25) / k * np.cos(k * a + rng.uniform(0, 2 * np.pi))
    r = np.clip(r, 0.3, None)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1) / r.max()


def _star(rng: np.random.Generator) -> NDArray[np.float64]:
    n = int(rng.integers(4, 9))
    a = np.arange(2 * n) * np.pi / n
    r = np.where(np.arange(2 * n) % 2 == 0, 1.0, rng.uniform(0.3, 0.6))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def _cross(rng: np.random.Generator) -> NDArray[np.float64]:
    w = rng.uniform(0.15, 0.35)
    pts = [(w, w), (1, w), (1, -w), (w, -w), (w, -1), (-w, -1), (-w, -w), (-1, -w), (-1, w), (-w, w), (-w, 1), (w, 1)]
    return np.array(pts, dtype=np.float64)


SHAPES: dict[str, Callable[[np.random.Generator], NDArray[np.float64]]] = {
    "polygon": _polygon,
    "ellipse": _ellipse,
    "bar": _bar,
    "blob": _blob,
    "star": _star,
    "cross": _cross,
}


def unit_shape(rng: np.random.Generator, family: str) -> NDArray[np.float64]:
    """A random polygon (M, 2) of ``family``, star-shaped about the origin, max radius ~1, random rotation."""
    if family not in SHAPES:
        raise PoolError(f"unknown shape family {family!r}; known: {sorted(SHAPES)}")
    pts = SHAPES[family](rng)
    theta = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return np.asarray(pts @ rot.T)


def polygon_mask(
    polygon_px: NDArray[np.float64], width: int, height: int, origin: tuple[int, int] = (0, 0)
) -> NDArray[np.bool_]:
    """Rasterise ``polygon_px`` (M, 2) image px into a (height, width) mask; its top-left pixel is ``origin`` (x, y)."""
    canvas = np.zeros((height, width), np.uint8)
    pts = np.round((polygon_px - np.asarray(origin, dtype=np.float64)) * 16.0).astype(np.int32)
    cv2.fillPoly(canvas, [pts], 1, lineType=cv2.LINE_8, shift=4)
    return canvas.astype(bool)


def _textured_from_pool(rng: np.random.Generator, tm: trimesh.Trimesh, pool: AppearancePool, scale_mm: float) -> Mesh:
    """``tm`` scaled to mm, faces unshared and box-mapped (uv from the plane facing each face) onto a pool image;
    smooth normals except across creases."""
    v = np.asarray(tm.vertices, dtype=np.float64)[np.asarray(tm.faces).reshape(-1)]
    face_n = np.repeat(np.asarray(tm.face_normals, dtype=np.float64), 3, axis=0)
    dominant = np.argmax(np.abs(face_n), axis=1)
    planes = np.array([[1, 2], [0, 2], [0, 1]])[dominant]
    uv = np.take_along_axis(v, planes, axis=1) * rng.uniform(0.4, 1.0) + rng.uniform(0, 1, 2)
    faces = np.arange(len(v)).reshape(-1, 3)
    vertex_n = np.asarray(tm.vertex_normals, dtype=np.float64)[np.asarray(tm.faces).reshape(-1)]
    smooth = (vertex_n * face_n).sum(axis=1) > np.cos(np.radians(30.0))  # keep creases (box edges) sharp
    normals = np.where(smooth[:, None], vertex_n, face_n)
    tex = pool.image(rng, 256, 256)
    return mesh_from_arrays(v * scale_mm, faces, uv=uv, texture=tex, normals=normals)


def _primitive(rng: np.random.Generator, kind: str) -> trimesh.Trimesh:
    """A unit-ish primitive (max extent ~1) of ``kind``."""
    if kind == "box":
        return trimesh.creation.box(extents=rng.uniform(0.3, 1.0, 3))
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=rng.uniform(0.15, 0.5), height=rng.uniform(0.5, 1.0), sections=32)
    if kind == "cone":
        return trimesh.creation.cone(radius=rng.uniform(0.2, 0.5), height=rng.uniform(0.5, 1.0), sections=32)
    if kind == "sphere_blob":
        s = trimesh.creation.icosphere(subdivisions=3)
        v = np.asarray(s.vertices)
        r = np.ones(len(v))
        for _ in range(4):
            r += rng.uniform(-0.2, 0.2) * np.sin(rng.uniform(1, 4) * v @ rng.normal(size=3))
        return trimesh.Trimesh(v * (0.5 * r)[:, None] * rng.uniform(0.5, 1.0, 3), s.faces, process=False)
    if kind == "torus":
        return trimesh.creation.torus(major_radius=0.35, minor_radius=rng.uniform(0.08, 0.15))
    if kind == "capsule":
        return trimesh.creation.capsule(height=rng.uniform(0.3, 0.7), radius=rng.uniform(0.12, 0.25))
    raise PoolError(f"unknown primitive {kind!r}")


def occluder_meshes(
    pool: AppearancePool, extra_paths: Sequence[Path] = (), size_mm: tuple[float, float] = (50.0, 130.0)
) -> list[Mesh]:
    """The occluder objects of ``pool``: ``N_OCCLUDER_MESHES`` procedural primitives of the pool's families
    (textured from the pool's photos/textures, deterministic), plus the meshes at ``extra_paths`` (mm)."""
    rng = np.random.default_rng([7, *pool.name.encode()])
    kinds = OBJECT_POOLS[pool.name]
    meshes = [
        _textured_from_pool(rng, _primitive(rng, kinds[i % len(kinds)]), pool, rng.uniform(*size_mm))
        for i in range(N_OCCLUDER_MESHES)
    ]
    meshes += [load_mesh(Path(p)) for p in extra_paths]
    return meshes
