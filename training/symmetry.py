"""Symmetric objects: one canonical ground-truth pose per image (paper section 5.1, BB8's rule).

Symmetries come from BOP's ``models_info.json``: ``symmetries_discrete`` (4x4 model->model rigid
transforms, mm) and ``symmetries_continuous`` (``axis``, ``offset`` mm: rotations by any angle about
the axis through the offset). A symmetry ``S`` leaves the object's appearance unchanged, so the poses
``P`` and ``P ∘ S`` (``X_c = R_m2c (S X) + t_m2c``) render the same image but project the box corners
differently. The network can only learn one of them, so the targets use a canonical representative:

* continuous (rotation about axis ``a`` through ``o``): rotate the model about ``a`` so that the camera,
  seen from the model, lies at azimuth 0 about ``a`` (azimuth measured in the plane orthogonal to
  ``a`` from the fixed reference direction :func:`reference_azimuth_direction`): "a single position
  around the rotation axis";
* discrete (and mirror-like flips expressed as rotations): among the poses ``P ∘ g`` for ``g`` in the
  symmetry group (identity included, closed under composition), keep the one whose camera direction,
  seen from the model's box centre, is closest to the fixed direction :data:`REFERENCE_VIEW`. The
  cells of this rule partition the view sphere into one region per group element: for a 180°
  symmetry that is "half the range", BB8's rule.

Both rules depend only on the pose modulo the symmetry, so the canonical pose of ``P`` and of
``P ∘ S`` are the same (tests pin it). Poses whose camera lies on the axis (continuous) or on a cell
border (discrete) are genuinely ambiguous; the rule still picks one deterministically.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from training.bop import ObjectInfo

FloatArray = NDArray[np.float64]

REFERENCE_VIEW = np.array([0.31, 0.52, 0.79]) / np.linalg.norm([0.31, 0.52, 0.79])
"""Unit direction (model frame) the discrete rule keeps the camera closest to; generic on purpose."""

MAX_GROUP_SIZE = 64


class SymmetryError(ValueError):
    """The symmetries of an object are malformed (non-rigid transform, zero axis, huge group)."""


def axis_angle_R(axis: ArrayLike, angle_rad: float) -> FloatArray:
    """Rotation (3, 3) by ``angle_rad`` about the unit-normalised ``axis`` (3,) (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


def reference_azimuth_direction(axis: ArrayLike) -> FloatArray:
    """Unit vector (3,) orthogonal to ``axis``: the model axis least aligned with it, made orthogonal."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    a = a / np.linalg.norm(a)
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    e = e - (e @ a) * a
    return e / np.linalg.norm(e)


@dataclass(frozen=True)
class ContinuousSymmetry:
    """Rotations by any angle about ``axis`` (3,) (unit) through ``offset`` (3,) mm, model frame."""

    axis: FloatArray
    offset: FloatArray

    def transform(self, angle_rad: float) -> FloatArray:
        """The symmetry (4, 4) for one angle: ``X -> R (X - offset) + offset``."""
        R = axis_angle_R(self.axis, angle_rad)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = self.offset - R @ self.offset
        return T


@dataclass(frozen=True)
class ObjectSymmetry:
    """All symmetries of one object.

    Attributes:
        discrete: the group of discrete symmetries (M, 4, 4), identity first, closed under composition.
        continuous: the continuous rotational symmetries (at most one is supported).
        centre: (3,) mm, model-frame point the discrete rule measures view directions from (box centre).
    """

    discrete: FloatArray
    continuous: tuple[ContinuousSymmetry, ...]
    centre: FloatArray

    @property
    def kind(self) -> Literal["none", "continuous", "discrete"]:
        """ModelMetadata's ``symmetry`` field: continuous wins when both kinds are present."""
        if self.continuous:
            return "continuous"
        return "discrete" if len(self.discrete) > 1 else "none"

    @classmethod
    def none(cls, centre: ArrayLike = (0.0, 0.0, 0.0)) -> ObjectSymmetry:
        return cls(np.eye(4)[None], (), np.asarray(centre, dtype=np.float64).reshape(3))

    @classmethod
    def from_models_info(
        cls,
        symmetries_discrete: Sequence[ArrayLike],
        symmetries_continuous: Sequence[Mapping[str, Sequence[float]]],
        centre: ArrayLike,
    ) -> ObjectSymmetry:
        """Build from BOP ``models_info`` fields (4x4 or flattened 16 transforms; ``axis``/``offset`` dicts)."""
        cont = []
        for s in symmetries_continuous:
            axis = np.asarray(s["axis"], dtype=np.float64).reshape(3)
            if np.linalg.norm(axis) < 1e-9:
                raise SymmetryError("continuous symmetry with a zero axis")
            offset = np.asarray(s.get("offset", (0.0, 0.0, 0.0)), dtype=np.float64).reshape(3)
            cont.append(ContinuousSymmetry(axis / np.linalg.norm(axis), offset))
        if len(cont) > 1:
            raise SymmetryError("more than one continuous symmetry (a sphere-like object) is not supported")
        mats = [np.asarray(S, dtype=np.float64).reshape(4, 4) for S in symmetries_discrete]
        for S in mats:
            if abs(np.linalg.det(S[:3, :3]) - 1.0) > 1e-3 or not np.allclose(
                S[:3, :3].T @ S[:3, :3], np.eye(3), atol=1e-3
            ):
                raise SymmetryError(f"discrete symmetry is not a proper rigid transform:\n{S}")
        return cls(close_group(mats), tuple(cont), np.asarray(centre, dtype=np.float64).reshape(3))

    def transforms(self, num_continuous: int = 36) -> FloatArray:
        """Symmetry transforms ``(M, 4, 4)`` for metrics: the discrete group times ``num_continuous`` angles."""
        if not self.continuous:
            return self.discrete
        c = self.continuous[0]
        angles = np.arange(num_continuous) * (2.0 * np.pi / num_continuous)
        return np.stack([c.transform(float(a)) @ g for a in angles for g in self.discrete])


def close_group(generators: Sequence[FloatArray], tol: float = 1e-3) -> FloatArray:
    """The group ``(M, 4, 4)`` generated by rigid transforms (identity first); raises past 64 elements.

    Two transforms are the same element when they differ by less than ``tol`` (rotation entries) and
    ``tol`` mm times 100 (translation).
    """
    elems: list[FloatArray] = [np.eye(4)]

    def known(T: FloatArray) -> bool:
        return any(
            np.abs(T[:3, :3] - E[:3, :3]).max() < tol and np.abs(T[:3, 3] - E[:3, 3]).max() < 100 * tol for E in elems
        )

    frontier = [np.asarray(g, dtype=np.float64) for g in generators]
    while frontier:
        T = frontier.pop()
        if known(T):
            continue
        elems.append(T)
        if len(elems) > MAX_GROUP_SIZE:
            raise SymmetryError(f"discrete symmetries generate more than {MAX_GROUP_SIZE} elements")
        frontier += [T @ E for E in elems] + [E @ T for E in elems]
    return np.stack(elems)


def compose_pose(R_m2c: ArrayLike, t_m2c: ArrayLike, S: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The pose ``P ∘ S``: ``X_c = R_m2c (S X) + t_m2c`` as ``(R (3, 3), t (3,) mm)``."""
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    return R @ S[:3, :3], R @ S[:3, 3] + t


def camera_in_model(R_m2c: ArrayLike, t_m2c: ArrayLike) -> FloatArray:
    """Camera centre (3,) mm in the model frame: ``-R^T t``."""
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    return -R.T @ np.asarray(t_m2c, dtype=np.float64).reshape(3)


def canonical_continuous(R_m2c: ArrayLike, t_m2c: ArrayLike, sym: ContinuousSymmetry) -> tuple[FloatArray, FloatArray]:
    """The pose ``P ∘ S(φ)`` whose camera lies at azimuth 0 about the symmetry axis (model frame)."""
    c = camera_in_model(R_m2c, t_m2c) - sym.offset
    e1 = reference_azimuth_direction(sym.axis)
    e2 = np.cross(sym.axis, e1)
    phi = float(np.arctan2(c @ e2, c @ e1))
    return compose_pose(R_m2c, t_m2c, sym.transform(phi))


def canonical_pose(R_m2c: ArrayLike, t_m2c: ArrayLike, sym: ObjectSymmetry) -> tuple[FloatArray, FloatArray]:
    """The canonical representative ``(R (3, 3), t (3,) mm)`` of a pose modulo the object's symmetries."""
    best: tuple[FloatArray, FloatArray] | None = None
    best_score = -np.inf
    for g in sym.discrete:
        R, t = compose_pose(R_m2c, t_m2c, g)
        if sym.continuous:
            R, t = canonical_continuous(R, t, sym.continuous[0])
        v = camera_in_model(R, t) - sym.centre
        score = float(v @ REFERENCE_VIEW) / max(float(np.linalg.norm(v)), 1e-12)
        if score > best_score + 1e-9:
            best, best_score = (R, t), score
    if best is None:
        raise SymmetryError("the symmetry group is empty")
    return best


def object_symmetry(info: ObjectInfo) -> ObjectSymmetry:
    """The object's symmetries from ``models_info``, views measured from its box centre."""
    return ObjectSymmetry.from_models_info(
        info.symmetries_discrete, info.symmetries_continuous, info.min_xyz + info.size_xyz / 2.0
    )
