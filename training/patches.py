"""The patch dataset: training patches and their heatmap targets, cut from BOP frames (paper section 4.1).

A :class:`FramePool` holds, for every training image of one object, a crop around the object (RGB,
visible mask) and the projected corners of the *canonical* pose (:mod:`training.symmetry`), all in
crop pixels. :class:`PatchBatches` draws whole batches from it in DataLoader worker processes:

* patch centres: ``on_mask_fraction`` uniformly on the visible mask, the rest uniformly in the
  visible box grown by ``near_margin_px`` (object border, background, occluders);
* patches are cut with the runtime's footprint (``service.patches``) after a small random affine
  perturbation about their centre (:mod:`training.augment`; the corner offsets are transformed with
  it), then HSV-jittered and normalised with ``service.patches.normalise``; with
  ``AugmentConfig.sensor_probability`` a frame's crop first goes through the camera effects of
  :mod:`training.sensor`;
* targets (:mod:`training.targets`): Gaussians when the patch overlaps the visible mask by at least
  ``min_overlap`` of its area, the uniform map otherwise;
* ``background_photo_fraction`` of each batch comes from background photographs (uniform targets).

Batches are yielded with targets scaled by ``H * W`` (the uniform map is 1), the quantity
:func:`training.network.heatmap_loss` compares, to keep that multiplication off the training process.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import IterableDataset, get_worker_info

from service.geometry import project
from service.patches import normalise
from training.augment import AugmentConfig, hsv_jitter, random_affines, sensor_crop, warp_offsets, warp_patches
from training.backgrounds import PHOTO_POOLS, load_photo
from training.bop import BopDataset
from training.network import NetworkConfig
from training.symmetry import ObjectSymmetry, canonical_pose
from training.targets import mask_overlap_fraction, patch_targets

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

TRAIN_BACKGROUND_PHOTOS = PHOTO_POOLS["train"]
"""Background-patch photographs: the data engine's training pool, never its test pool (training.backgrounds)."""


class EmptyPoolError(ValueError):
    """No usable frame of the requested object was found."""


@dataclass(frozen=True)
class FrameCrop:
    """One training image of the object, cropped around it.

    Attributes:
        rgb: (h, w, 3) uint8 crop.
        mask_visib: (h, w) bool visible mask of the object in the crop.
        corners_2d: (8, 2) px canonical projected corners, crop coordinates.
        box_xyxy: (4,) int, sampling box (visible box grown by the near margin), crop coordinates.
    """

    rgb: NDArray[np.uint8]
    mask_visib: NDArray[np.bool_]
    corners_2d: NDArray[np.float64]
    box_xyxy: NDArray[np.int64]


@dataclass
class FramePool:
    """The training images of one object, ready for patch sampling."""

    crops: list[FrameCrop]

    def __len__(self) -> int:
        return len(self.crops)

    @classmethod
    def from_bop(
        cls,
        dataset: BopDataset,
        obj_id: int,
        corners_3d: NDArray[np.float64],
        symmetry: ObjectSymmetry,
        near_margin_px: int = 32,
        patch_size: int = 32,
        min_visib_fract: float = 0.05,
        max_frames: int | None = None,
    ) -> FramePool:
        """Crop every instance of ``obj_id`` with ``visib_fract >= min_visib_fract`` of a BOP split."""
        crops: list[FrameCrop] = []
        margin = near_margin_px + patch_size  # a centre in the sampling box never sees past the crop
        for frame in dataset.frames():
            for k, inst in enumerate(frame.instances):
                if inst.obj_id != obj_id or inst.visib_fract < min_visib_fract or inst.bbox_visib[2] <= 0:
                    continue
                rgb = dataset.rgb(frame)
                mask = dataset.mask_visib(frame, k)
                R, t = canonical_pose(inst.R_m2c, inst.t_m2c, symmetry)
                corners = project(corners_3d, frame.K, R, t)
                crops.append(crop_frame(rgb, mask, corners, inst.bbox_visib, near_margin_px, margin))
                if max_frames is not None and len(crops) >= max_frames:
                    return cls(crops)
        if not crops:
            raise EmptyPoolError(f"no frame of {dataset.split_dir} shows object {obj_id}")
        return cls(crops)


def crop_frame(
    rgb: NDArray[np.uint8],
    mask_visib: NDArray[np.bool_],
    corners_2d: NDArray[np.float64],
    bbox_visib: tuple[int, int, int, int],
    near_margin_px: int,
    crop_margin_px: int,
) -> FrameCrop:
    """Crop an image (H, W, 3), its visible mask (H, W) and corners (8, 2) px to the box ``bbox_visib`` + margin."""
    x, y, w, h = bbox_visib
    H, W = mask_visib.shape
    x0, y0 = max(x - crop_margin_px, 0), max(y - crop_margin_px, 0)
    x1, y1 = min(x + w + crop_margin_px, W), min(y + h + crop_margin_px, H)
    box = np.array(
        [max(x - near_margin_px, 0) - x0, max(y - near_margin_px, 0) - y0,
         min(x + w + near_margin_px, W) - x0, min(y + h + near_margin_px, H) - y0],
        dtype=np.int64,
    )  # fmt: skip
    return FrameCrop(
        rgb=np.ascontiguousarray(rgb[y0:y1, x0:x1]),
        mask_visib=np.ascontiguousarray(mask_visib[y0:y1, x0:x1]),
        corners_2d=np.asarray(corners_2d, dtype=np.float64) - np.array([x0, y0], dtype=np.float64),
        box_xyxy=box,
    )


def corner_reachability(pool: FramePool, net: NetworkConfig, rng: np.random.Generator, per_frame: int = 100) -> float:
    """Fraction of (visible-mask pixel, corner) pairs whose corner falls inside that patch's heatmap.

    Patch centres are drawn uniformly on the visible masks of the pool's images, ``per_frame`` each.
    """
    grid = net.grid
    inside = total = 0
    for crop in pool.crops:
        ys, xs = np.nonzero(crop.mask_visib)
        if len(xs) == 0:
            continue
        idx = rng.integers(0, len(xs), per_frame)
        centres = np.stack([xs[idx], ys[idx]], axis=1).astype(np.float64)
        offsets = crop.corners_2d[None] - centres[:, None, :]
        rc = grid.offset_to_cell(offsets.reshape(-1, 2))
        ok = (rc[:, 0] > -0.5) & (rc[:, 0] < grid.height - 0.5) & (rc[:, 1] > -0.5) & (rc[:, 1] < grid.width - 0.5)
        inside += int(ok.sum())
        total += len(ok)
    return inside / max(total, 1)


def load_background_photos(names: Sequence[str]) -> list[NDArray[np.uint8]]:
    """scikit-image's bundled photographs ``names`` as (H, W, 3) uint8 RGB (``training.backgrounds.load_photo``)."""
    return [load_photo(name) for name in names]


@dataclass(frozen=True)
class SamplingConfig:
    """How a batch is drawn.

    Attributes:
        batch_size: patches per batch.
        frames_per_batch: distinct training images per batch (patches spread evenly over them).
        on_mask_fraction: share of object patches centred on a visible-mask pixel.
        near_margin_px: the other object patches are centred in the visible box grown by this.
        min_overlap: a patch whose area is at least this fraction visible object gets Gaussian targets.
        background_photo_fraction: share of the batch cut from background photographs.
        augment: patch-level augmentation ranges.
    """

    batch_size: int = 64
    frames_per_batch: int = 16
    on_mask_fraction: float = 0.75
    near_margin_px: int = 32
    min_overlap: float = 0.1
    background_photo_fraction: float = 0.1
    augment: AugmentConfig = field(default_factory=AugmentConfig)


@dataclass(frozen=True)
class PatchBatch:
    """Normalised patches ``(B, 3, P, P)`` float32, scaled targets ``(B, 8, H, W)`` float32, on-object ``(B,)``."""

    patches: NDArray[np.float32]
    targets_scaled: NDArray[np.float32]
    on_object: NDArray[np.bool_]


def sample_batch(
    pool: FramePool,
    backgrounds: Sequence[NDArray[np.uint8]],
    net: NetworkConfig,
    cfg: SamplingConfig,
    rng: np.random.Generator,
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> PatchBatch:
    """One training batch (see the module docstring)."""
    grid, P = net.grid, net.patch_size
    n_bg = round(cfg.batch_size * cfg.background_photo_fraction) if backgrounds else 0
    n_obj = cfg.batch_size - n_bg
    frames = rng.choice(len(pool), size=min(cfg.frames_per_batch, n_obj), replace=len(pool) < cfg.frames_per_batch)
    per_frame = np.full(len(frames), n_obj // len(frames))
    per_frame[: n_obj % len(frames)] += 1
    patches, offsets, on = [], [], []
    for fi, n in zip(frames, per_frame, strict=True):
        crop = pool.crops[int(fi)]
        centres = sample_centres(crop, int(n), cfg.on_mask_fraction, rng)
        M = random_affines(int(n), rng, cfg.augment)
        patches.append(warp_patches(sensor_crop(crop.rgb, rng, cfg.augment), centres, M, P))
        offsets.append(warp_offsets(crop.corners_2d[None] - centres[:, None, :].astype(np.float64), M))
        on.append(mask_overlap_fraction(crop.mask_visib, centres, P) >= cfg.min_overlap)
    if n_bg:
        patches.append(background_patches(backgrounds, n_bg, P, rng, cfg.augment))
        offsets.append(np.zeros((n_bg, 8, 2)))
        on.append(np.zeros(n_bg, dtype=bool))
    all_patches = hsv_jitter(np.concatenate(patches), rng, cfg.augment)
    all_offsets = np.concatenate(offsets)
    all_on = np.concatenate(on)
    zeros = np.zeros((len(all_offsets), 2))
    targets = patch_targets(zeros, all_offsets, all_on, grid, net.sigma_px)
    targets *= np.float32(grid.height * grid.width)
    return PatchBatch(normalise(all_patches, mean, std), targets, all_on)


def sample_centres(crop: FrameCrop, n: int, on_mask_fraction: float, rng: np.random.Generator) -> NDArray[np.int64]:
    """``n`` integer patch centres ``(n, 2)`` in crop pixels: on the visible mask or in the sampling box."""
    n_on = int(rng.binomial(n, on_mask_fraction))
    ys, xs = np.nonzero(crop.mask_visib)
    if len(xs) == 0:
        n_on = 0
    idx = rng.integers(0, max(len(xs), 1), n_on)
    on = np.stack([xs[idx], ys[idx]], axis=1) if n_on else np.zeros((0, 2), dtype=np.int64)
    x0, y0, x1, y1 = crop.box_xyxy
    near = np.stack([rng.integers(x0, max(x1, x0 + 1), n - n_on), rng.integers(y0, max(y1, y0 + 1), n - n_on)], axis=1)
    return np.concatenate([on, near]).astype(np.int64)


def background_patches(
    photos: Sequence[NDArray[np.uint8]], n: int, size: int, rng: np.random.Generator, aug: AugmentConfig
) -> NDArray[np.uint8]:
    """``n`` patches ``(n, size, size, 3)`` from random places of random photos, random scale 0.5-2."""
    out = np.empty((n, size, size, 3), dtype=np.uint8)
    which = rng.integers(0, len(photos), n)
    for i, w in enumerate(which):
        im = photos[int(w)]
        h, wd = im.shape[:2]
        c = np.array([[rng.integers(size, wd - size), rng.integers(size, h - size)]])
        M = random_affines(1, rng, aug) * rng.uniform(0.5, 2.0)
        out[i] = warp_patches(im, c, M, size)[0]
    return out


def worker_rng(*key: int) -> np.random.Generator:
    """This DataLoader worker's generator, seeded by ``(*key, worker id)`` (worker 0 outside a worker)."""
    info = get_worker_info()
    worker = info.id if info is not None else 0
    return np.random.default_rng([*key, worker])


class PatchBatches(IterableDataset[dict[str, torch.Tensor]]):
    """An endless stream of batches; each DataLoader worker (and each DDP rank) draws its own.

    The stream of worker ``w`` of rank ``r`` is seeded by ``(seed, start_iteration, r, w)``, so a
    resumed run does not replay the batches it has already seen.
    """

    def __init__(
        self,
        pool: FramePool,
        backgrounds: Sequence[NDArray[np.uint8]],
        net: NetworkConfig,
        cfg: SamplingConfig,
        seed: int,
        rank: int = 0,
        start_iteration: int = 0,
    ) -> None:
        super().__init__()
        self.pool = pool
        self.backgrounds = list(backgrounds)
        self.net = net
        self.cfg = cfg
        self.seed = seed
        self.rank = rank
        self.start_iteration = start_iteration

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        rng = worker_rng(self.seed, self.start_iteration, self.rank)
        while True:
            b = sample_batch(self.pool, self.backgrounds, self.net, self.cfg, rng)
            yield {
                "patches": torch.from_numpy(b.patches),
                "targets_scaled": torch.from_numpy(b.targets_scaled),
                "on_object": torch.from_numpy(b.on_object),
            }
