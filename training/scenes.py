"""Scene synthesis: one image of the target object with a ground-truth pose, background, clutter and
occluders whose occluded fraction of the target's silhouette lies in an asked range.

One image, given its own ``np.random.Generator``:

1. pose: viewpoint uniform over the view sphere (elevation range), random in-plane rotation,
   distance ``|t_m2c|`` uniform in a range, projected centre uniform in the image minus a margin;
2. the target rendered alone gives its full silhouette ``mask``;
3. occluders (2D shapes painted over the image and/or 3D objects rendered between camera and
   target; a shape where an object has no room in front of the target) are placed one by one,
   each bisecting its size (shapes) or its offset (objects) until the cumulative occluded
   fraction reaches its share of an occlusion drawn in ``occlusion``;
4. distractors that cannot occlude the target (shapes painted into the background, objects behind
   the target) add clutter;
5. one render of everything gives the visible part ``mask_visib``; the achieved occlusion
   ``1 - |mask_visib| / |mask|`` is checked against ``occlusion`` and the image is redone if outside;
6. background, composite, photometric augmentation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from service.geometry import K_from_intrinsics, look_at_R_m2c
from training.augment_image import AugmentConfig, augment
from training.backgrounds import AppearancePool
from training.mesh import Mesh
from training.occluders import SHAPE_POOLS, polygon_mask, unit_shape
from training.render import Instance, Light, Renderer

OccluderKind = Literal["shapes", "objects", "both"]
LINEMOD_INTRINSICS = (572.4114, 573.57043, 325.2611, 242.04899)


class SceneError(RuntimeError):
    """No image satisfying the configuration was found within the attempt budget."""


@dataclass(frozen=True)
class SceneConfig:
    """What ``SceneSynthesizer`` makes.

    Attributes:
        width, height: image size, px.
        intrinsics: ``(fx, fy, cx, cy)`` px.
        distance_mm: (lo, hi) range of ``|t_m2c|``.
        elevation_deg: (lo, hi) viewpoint elevation over the model's xy plane; (-90, 90) = full sphere.
        margin_frac: projected model origin kept this fraction of ``min(width, height)`` from the border.
        occlusion: (lo, hi) occluded fraction of the target's silhouette; (0, 0) = no occluder.
        occluders: which occluder kinds to use.
        pool: appearance/occluder pool (``"train"`` or ``"test"``).
        max_occluders: occluders per occluded image, 1..max.
        max_distractors: clutter items per image (never occluding the target), 0..max.
        min_px: smallest silhouette (px) accepted for the target.
        max_attempts: images tried before ``SceneError``.
        with_depth: also return the depth of the rendered objects.
        augment: photometric augmentation.
    """

    width: int = 640
    height: int = 480
    intrinsics: tuple[float, float, float, float] = LINEMOD_INTRINSICS
    distance_mm: tuple[float, float] = (600.0, 1000.0)
    elevation_deg: tuple[float, float] = (-90.0, 90.0)
    margin_frac: float = 0.1
    occlusion: tuple[float, float] = (0.0, 0.0)
    occluders: OccluderKind = "both"
    pool: Literal["train", "test"] = "train"
    max_occluders: int = 2
    max_distractors: int = 2
    min_px: int = 200
    max_attempts: int = 50
    with_depth: bool = False
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def K(self) -> NDArray[np.float64]:
        return K_from_intrinsics(*self.intrinsics)


@dataclass(frozen=True)
class SceneSample:
    """One synthesised image and its ground truth.

    Attributes:
        rgb: (H, W, 3) uint8.
        mask: (H, W) full silhouette of the target.
        mask_visib: (H, W) its visible part.
        depth_mm: (H, W) float32 camera z of rendered objects (0 on background and painted shapes), or None.
        K: (3, 3) intrinsics.
        R_m2c, t_m2c: (3, 3), (3,) mm, target pose.
        occlusion: achieved occluded fraction ``1 - |mask_visib| / |mask|``.
    """

    rgb: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    mask_visib: NDArray[np.bool_]
    depth_mm: NDArray[np.float32] | None
    K: NDArray[np.float64]
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    occlusion: float


def sample_rotation(
    rng: np.random.Generator, elevation_deg: tuple[float, float] = (-90.0, 90.0)
) -> NDArray[np.float64]:
    """``R_m2c`` (3, 3): viewpoint uniform on the sphere band (area-uniform in elevation), random in-plane angle.

    For the full sphere this is a uniformly random rotation.
    """
    lo, hi = np.sin(np.radians(elevation_deg[0])), np.sin(np.radians(elevation_deg[1]))
    z = rng.uniform(lo, hi)
    az = rng.uniform(0, 2 * np.pi)
    rxy = np.sqrt(max(0.0, 1.0 - z * z))
    view = np.array([rxy * np.cos(az), rxy * np.sin(az), z])
    up = np.array([0.0, 0.0, 1.0]) if rxy > 1e-6 else np.array([0.0, 1.0, 0.0])
    R_view = look_at_R_m2c(view, up)
    g = rng.uniform(0, 2 * np.pi)
    Rz = np.array([[np.cos(g), -np.sin(g), 0.0], [np.sin(g), np.cos(g), 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(Rz @ R_view)


def translation_through_pixel(
    K: NDArray[np.float64], uv: NDArray[np.float64], distance_mm: float
) -> NDArray[np.float64]:
    """``t`` (3,) mm at ``distance_mm`` from the camera centre on the ray through pixel ``uv`` (2,)."""
    ray = np.linalg.solve(K, np.array([uv[0], uv[1], 1.0]))
    return np.asarray(ray / np.linalg.norm(ray) * distance_mm)


def sample_light(rng: np.random.Generator) -> Light:
    """Random Phong light from the camera's side of the scene."""
    d = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.3, 1.0)])
    d /= np.linalg.norm(d)
    return Light(
        direction_c=(float(d[0]), float(d[1]), float(d[2])),
        ambient=float(rng.uniform(0.25, 0.55)),
        diffuse=float(rng.uniform(0.45, 0.85)),
        specular=float(rng.uniform(0.0, 0.35)),
        shininess=float(rng.uniform(8, 64)),
    )


def shift_mask(mask: NDArray[np.bool_], dx: int, dy: int) -> NDArray[np.bool_]:
    """``mask`` (H, W) moved by ``(dx, dy)`` px, zero-filled."""
    h, w = mask.shape
    out = np.zeros_like(mask)
    if abs(dx) >= w or abs(dy) >= h:
        return out
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = mask[ys, xs]
    return out


@dataclass(frozen=True)
class _Shape:
    polygon_px: NDArray[np.float64]
    texture: NDArray[np.uint8]


@dataclass
class _Placement:
    shapes: list[_Shape] = field(default_factory=list)
    objects: list[Instance] = field(default_factory=list)
    occluded: NDArray[np.bool_] | None = None


def _bisect(
    f_at: Callable[[float], float], lo: float, hi: float, goal: float, increasing: bool, steps: int = 14
) -> float:
    """Parameter in [lo, hi] where the monotone ``f_at`` crosses ``goal``."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        below = f_at(mid) < goal
        if below == increasing:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class SceneSynthesizer:
    """Makes ``SceneSample`` images of one target mesh (owns a ``Renderer``, i.e. one GL context).

    Args:
        config: what to make.
        target: the object of interest (mm).
        occluder_meshes: objects that may occlude the target or clutter the scene (mm).
        pool: appearance pool; loaded from ``config.pool`` when None.
    """

    def __init__(
        self,
        config: SceneConfig,
        target: Mesh,
        occluder_meshes: Sequence[Mesh] = (),
        pool: AppearancePool | None = None,
    ) -> None:
        lo, hi = config.occlusion
        if not 0.0 <= lo <= hi < 1.0:
            raise ValueError(f"occlusion range must satisfy 0 <= lo <= hi < 1, got {config.occlusion}")
        if config.occluders in ("objects", "both") and hi > 0 and not occluder_meshes:
            raise ValueError("object occluders asked for but no occluder meshes given")
        self.config = config
        self.K = config.K()
        self.pool = pool if pool is not None else AppearancePool.load(config.pool)
        self.shape_families = SHAPE_POOLS[config.pool]
        self.renderer = Renderer(config.width, config.height)
        self.target = self.renderer.add_mesh(target)
        self.target_radius = target.radius_mm()
        self.occluders = [self.renderer.add_mesh(m) for m in occluder_meshes]
        self.occluder_radii = [m.radius_mm() for m in occluder_meshes]

    def release(self) -> None:
        self.renderer.release()

    # ------------------------------------------------------------------ pieces

    def _sample_target(self, rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        cfg = self.config
        margin = cfg.margin_frac * min(cfg.width, cfg.height)
        uv = np.array([rng.uniform(margin, cfg.width - 1 - margin), rng.uniform(margin, cfg.height - 1 - margin)])
        R = sample_rotation(rng, cfg.elevation_deg)
        t = translation_through_pixel(self.K, uv, rng.uniform(*cfg.distance_mm))
        return R, t

    def _kind(self, rng: np.random.Generator) -> str:
        kind = self.config.occluders
        if kind == "both":
            return "shapes" if rng.random() < 0.5 or not self.occluders else "objects"
        return kind

    def _random_point(self, rng: np.random.Generator, mask: NDArray[np.bool_]) -> NDArray[np.float64]:
        ys, xs = np.nonzero(mask)
        i = int(rng.integers(len(xs)))
        return np.array([xs[i], ys[i]], dtype=np.float64)

    def _place_shape(
        self, rng: np.random.Generator, full: NDArray[np.bool_], occluded: NDArray[np.bool_], area: int, goal: float
    ) -> tuple[_Shape, NDArray[np.bool_]]:
        cfg = self.config
        family = self.shape_families[int(rng.integers(len(self.shape_families)))]
        unit = unit_shape(rng, family)
        ys, xs = np.nonzero(full)
        r_px = 0.5 * max(float(np.ptp(xs)), float(np.ptp(ys)), 4.0)
        centre = self._random_point(rng, full) + rng.normal(0.0, 0.5 * r_px, 2)
        x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
        full_box, occ_box = full[y0:y1, x0:x1], occluded[y0:y1, x0:x1]

        def frac(scale: float) -> float:
            m = polygon_mask(centre + scale * unit, x1 - x0, y1 - y0, (x0, y0))
            return float(np.count_nonzero(full_box & (occ_box | m))) / area

        s_max = float(np.hypot(cfg.width, cfg.height))
        scale = _bisect(frac, 0.0, s_max, goal, increasing=True)
        poly = centre + scale * unit
        texture = self.pool.image(rng, cfg.width, cfg.height)
        return _Shape(poly, texture), polygon_mask(poly, cfg.width, cfg.height)

    def _place_object(
        self,
        rng: np.random.Generator,
        t_target: NDArray[np.float64],
        full: NDArray[np.bool_],
        occluded: NDArray[np.bool_],
        area: int,
        goal: float,
    ) -> tuple[Instance, NDArray[np.bool_]] | None:
        j = int(rng.integers(len(self.occluders)))
        r_o = self.occluder_radii[j]
        dist_t = float(np.linalg.norm(t_target))
        far = dist_t - self.target_radius - r_o - 10.0
        near = max(0.35 * dist_t, r_o + 50.0)
        if far <= near:
            return None
        dist_o = rng.uniform(near, far)
        anchor = self._random_point(rng, full)
        R = sample_rotation(rng)
        inst = Instance(self.occluders[j], R, translation_through_pixel(self.K, anchor, dist_o))
        alone = self.renderer.render(self.K, [inst], with_rgb=False).instance == 1
        if not alone.any():
            return None
        theta = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.cos(theta), np.sin(theta)])

        def shifted(d: float) -> NDArray[np.bool_]:
            dx, dy = np.rint(direction * d).astype(int)
            return shift_mask(alone, int(dx), int(dy))

        def frac(d: float) -> float:
            return float(np.count_nonzero(full & (occluded | shifted(d)))) / area

        d_max = float(np.hypot(self.config.width, self.config.height))
        d = _bisect(frac, 0.0, d_max, goal, increasing=False) if frac(0.0) > goal else 0.0
        dx, dy = np.rint(direction * d).astype(int)
        uv = anchor + np.array([dx, dy], dtype=np.float64)
        placed = Instance(self.occluders[j], R, translation_through_pixel(self.K, uv, dist_o))
        return placed, shifted(d)

    def _distractors(
        self, rng: np.random.Generator, t_target: NDArray[np.float64]
    ) -> tuple[list[_Shape], list[Instance]]:
        cfg = self.config
        shapes: list[_Shape] = []
        objects: list[Instance] = []
        for _ in range(int(rng.integers(0, cfg.max_distractors + 1))):
            kind = self._kind(rng)
            uv = np.array([rng.uniform(0, cfg.width), rng.uniform(0, cfg.height)])
            if kind == "shapes":
                family = self.shape_families[int(rng.integers(len(self.shape_families)))]
                poly = uv + rng.uniform(20, 0.3 * min(cfg.width, cfg.height)) * unit_shape(rng, family)
                shapes.append(_Shape(poly, self.pool.image(rng, cfg.width, cfg.height)))
            else:
                j = int(rng.integers(len(self.occluders)))
                dist = (
                    float(np.linalg.norm(t_target)) + self.target_radius + self.occluder_radii[j] + rng.uniform(20, 300)
                )
                objects.append(
                    Instance(self.occluders[j], sample_rotation(rng), translation_through_pixel(self.K, uv, dist))
                )
        return shapes, objects

    def _occlude(
        self,
        rng: np.random.Generator,
        t_target: NDArray[np.float64],
        full: NDArray[np.bool_],
        area: int,
        goal_total: float,
    ) -> _Placement:
        placement = _Placement(occluded=np.zeros_like(full))
        if goal_total <= 0.0:
            return placement
        n = int(rng.integers(1, self.config.max_occluders + 1))
        shares = np.sort(rng.uniform(0.0, 1.0, n - 1))
        goals = [*(goal_total * s for s in shares), goal_total]
        for goal in goals:
            assert placement.occluded is not None
            kind = self._kind(rng)
            placed_object = (
                self._place_object(rng, t_target, full, placement.occluded, area, goal) if kind == "objects" else None
            )
            if placed_object is not None:
                inst, m = placed_object
                placement.objects.append(inst)
            else:
                shape, m = self._place_shape(rng, full, placement.occluded, area, goal)
                placement.shapes.append(shape)
            placement.occluded = placement.occluded | m
        return placement

    # -------------------------------------------------------------------- main

    def sample(self, rng: np.random.Generator) -> SceneSample:
        """One image with the target's occluded fraction inside ``config.occlusion``.

        Raises:
            SceneError: no such image within ``config.max_attempts`` tries.
        """
        cfg = self.config
        lo, hi = cfg.occlusion
        for _ in range(cfg.max_attempts):
            R, t = self._sample_target(rng)
            target = Instance(self.target, R, t)
            full = self.renderer.render(self.K, [target], with_rgb=False).instance == 1
            area = int(np.count_nonzero(full))
            if area < cfg.min_px:
                continue
            goal = rng.uniform(lo, hi)
            placement = self._occlude(rng, t, full, area, goal)
            d_shapes, d_objects = self._distractors(rng, t)
            light = sample_light(rng)
            scene = self.renderer.render(self.K, [target, *placement.objects, *d_objects], light)
            painted = np.zeros_like(full)
            masks = [polygon_mask(s.polygon_px, cfg.width, cfg.height) for s in placement.shapes]
            for m in masks:
                painted |= m
            visib = (scene.instance == 1) & ~painted & full
            occlusion = 1.0 - np.count_nonzero(visib) / area
            if not lo - 1e-9 <= occlusion <= hi + 1e-9:
                continue
            image = self.pool.image(rng, cfg.width, cfg.height)
            for s in d_shapes:
                m = polygon_mask(s.polygon_px, cfg.width, cfg.height)
                image[m] = s.texture[m]
            assert scene.rgb is not None
            drawn = scene.instance > 0
            image[drawn] = scene.rgb[drawn]
            for s, m in zip(placement.shapes, masks, strict=True):
                image[m] = s.texture[m]
            image = augment(rng, image, cfg.augment)
            depth = None
            if cfg.with_depth:
                depth = np.where(drawn & ~painted, scene.depth_mm, 0.0).astype(np.float32)
            return SceneSample(image, full, visib, depth, self.K, R, t, float(occlusion))
        raise SceneError(
            f"no image with occlusion in [{lo}, {hi}] and >= {cfg.min_px} px after {cfg.max_attempts} attempts"
        )
