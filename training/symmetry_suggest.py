"""A symmetry suggested from a mesh's shape and colours, in ``patchpose synth --symmetry`` terms.

For each model axis (through the model origin, as the ``--symmetry`` flags mean it) the mesh's surface,
sampled with its colours, is rotated and compared with another sample of the same surface: a body of
revolution matches itself at every tested angle (``continuous-<axis>``), a box with two equal sides at a
quarter turn (``discrete-<axis>:4``). A rotation *matches* when the mean distance of the rotated points to
their nearest neighbours, and the mean colour difference of those pairs, are within a margin of the same
numbers between two independent samples (the sampling's own noise). A shape that repeats while its colours
do not (a printed box) needs no symmetry: the suggestion is then none, and the message says why.

A suggestion is only printed; it is applied when the user passes its flag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from training.mesh import Mesh, sample_texture
from training.symmetry import axis_angle_R

AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
CONTINUOUS_TEST_DEG = (23.0, 71.0, 137.0, 211.0, 290.0)
"""Angles a body of revolution must match at (generic, so that no discrete symmetry passes them all)."""
DISCRETE_ORDERS = (8, 6, 4, 3, 2)
SAMPLES = 6000
GEOMETRY_MARGIN = 1.5
"""A match's mean distance is at most this times the samples' own, plus :data:`GEOMETRY_SLACK` x diameter."""
GEOMETRY_SLACK = 0.003
COLOUR_SLACK = 0.04
"""A match's mean colour difference (0-1 per channel) is at most 1.5 x the samples' own plus this."""


@dataclass(frozen=True)
class SymmetrySuggestion:
    """What the shape and colours say: the ``--symmetry`` flag to suggest (``None``: none) and why.

    ``shape_only``: the flags of the symmetries of the shape alone (the colours not compared), best first.
    """

    flag: str | None
    shape_only: tuple[str, ...]
    message: str


def surface_sample(mesh: Mesh, n: int, rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``n`` points (n, 3) mm uniform on the surface by area and their colours (n, 3) in [0, 1]."""
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    idx = f[face]
    points = np.einsum("nk,nkd->nd", w, v[idx])
    colours = np.einsum("nk,nkd->nd", w, mesh.colors.astype(np.float64)[idx])
    if mesh.textured:
        uv = np.einsum("nk,nkd->nd", w, mesh.uv.astype(np.float64)[idx])
        colours = colours * sample_texture(mesh.texture, uv)
    return points, colours


def _mismatch(
    tree: cKDTree, ref_colours: NDArray[np.float64], points: NDArray[np.float64], colours: NDArray[np.float64]
) -> tuple[float, float]:
    dist, nearest = tree.query(points)
    return float(np.mean(dist)), float(np.mean(np.abs(colours - ref_colours[nearest])))


def suggest_symmetry(mesh: Mesh, seed: int = 0) -> SymmetrySuggestion:
    """The symmetry the mesh's shape and colours show (module docstring)."""
    rng = np.random.default_rng(seed)
    ref_pts, ref_col = surface_sample(mesh, SAMPLES, rng)
    pts, col = surface_sample(mesh, SAMPLES, rng)
    tree = cKDTree(ref_pts)
    noise_geo, noise_col = _mismatch(tree, ref_col, pts, col)
    geo_limit = GEOMETRY_MARGIN * noise_geo + GEOMETRY_SLACK * mesh.diameter_mm()
    col_limit = GEOMETRY_MARGIN * noise_col + COLOUR_SLACK

    def matches(axis: str, angles_deg: tuple[float, ...]) -> tuple[bool, bool]:
        shape = appearance = True
        for deg in angles_deg:
            R = axis_angle_R(AXES[axis], np.deg2rad(deg))
            geo, colour = _mismatch(tree, ref_col, pts @ R.T, col)
            shape &= geo <= geo_limit
            appearance &= geo <= geo_limit and colour <= col_limit
        return shape, appearance

    shape_flags: list[str] = []
    full_flags: list[str] = []
    for axis in AXES:
        shape, full = matches(axis, CONTINUOUS_TEST_DEG)
        if shape:
            shape_flags.append(f"continuous-{axis}")
        if full:
            full_flags.append(f"continuous-{axis}")
        for order in DISCRETE_ORDERS:
            angles = tuple(360.0 * k / order for k in range(1, order))
            s, a = matches(axis, angles)
            if s and not shape:
                shape_flags.append(f"discrete-{axis}:{order}")
                shape = True
            if a and not full:
                full_flags.append(f"discrete-{axis}:{order}")
                full = True
    shape_flags.sort(key=_rank)
    full_flags.sort(key=_rank)
    if full_flags:
        others = (
            f" (also {', '.join(full_flags[1:])}: a sidecar object.json can list them all)" if full_flags[1:] else ""
        )
        return SymmetrySuggestion(
            full_flags[0],
            tuple(shape_flags),
            f"the shape and its colours repeat under {full_flags[0]}{others}: if that is right, pass "
            f"--symmetry {full_flags[0]}",
        )
    if shape_flags:
        return SymmetrySuggestion(
            None,
            tuple(shape_flags),
            f"the shape repeats under {', '.join(shape_flags)} but its colours do not: no symmetry suggested",
        )
    return SymmetrySuggestion(None, (), "no symmetry found in the shape")


def _rank(flag: str) -> tuple[int, int]:
    """Continuous first, then the larger discrete order."""
    if flag.startswith("continuous"):
        return (0, 0)
    return (1, -int(flag.rsplit(":", 1)[1]))
