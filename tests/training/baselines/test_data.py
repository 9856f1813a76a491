"""Region sampling: the cut image and the corner targets agree under every augmentation; crops hold every region."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from training.augment import AugmentConfig
from training.baselines.config import preset
from training.baselines.data import RegionBatches, RegionPool, RegionSamplingConfig, crop_margin_px, sample_regions
from training.bop import BopDataset
from training.patches import IMAGENET_MEAN, IMAGENET_STD, FrameCrop, FramePool

from ..fake_bop import WH
from .conftest import region_pool

GEOMETRY_ONLY = AugmentConfig(
    hue_shift_deg=0.0, saturation_scale=(1.0, 1.0), value_scale=(1.0, 1.0), rotation_deg=30.0,
    scale_range=(0.8, 1.2), noise_std=0.0,
)  # fmt: skip


def blob_pool(blob_xy: tuple[float, float], side: int) -> RegionPool:
    """One 200 x 200 crop, black but for a Gaussian blob (std 2 px) at corner 0; the visible box centred at 100."""
    yy, xx = np.mgrid[0:200, 0:200]
    blob = 255.0 * np.exp(-((xx - blob_xy[0]) ** 2 + (yy - blob_xy[1]) ** 2) / (2 * 2.0**2))
    rgb = np.repeat(blob[:, :, None], 3, axis=2).astype(np.uint8)
    corners = np.tile(np.array([blob_xy]), (8, 1)) + np.arange(8.0)[:, None]  # corner 0 on the blob
    mask = np.zeros((200, 200), dtype=bool)
    mask[60:140, 60:140] = True
    crop = FrameCrop(rgb, mask, corners, np.array([60, 60, 140, 140]))
    return RegionPool(FramePool([crop]), np.array([[100.0, 100.0]]), side)


def test_the_cut_region_shows_corner_zero_where_its_target_says() -> None:
    cfg = preset("bb8")
    sampling = RegionSamplingConfig(batch_size=24, shift_fraction=0.1, augment=GEOMETRY_ONLY)
    batch = sample_regions(blob_pool((88.3, 121.6), 120), cfg, sampling, np.random.default_rng(3))
    n = cfg.input_size
    std, mean = np.asarray(IMAGENET_STD)[:, None, None], np.asarray(IMAGENET_MEAN)[:, None, None]
    img = ((batch.inputs * std + mean) * 255.0)[:, 0]  # (B, n, n) red channel, 0..255
    w = np.clip(img - 10.0, 0.0, None)
    ys, xs = np.mgrid[0:n, 0:n]
    seen = np.stack([(w * xs).sum((1, 2)), (w * ys).sum((1, 2))], axis=1) / w.sum((1, 2))[:, None]  # centroids
    uv_seen = (seen - (n - 1) / 2) / (n / 2)
    assert np.abs(uv_seen - batch.corners_uv[:, 0]).max() < 0.3 / (n / 2)  # a third of an input pixel
    assert np.ptp(batch.corners_uv[:, 0], axis=0).min() > 0.1  # the augmentation did move it


def test_crops_hold_every_region(fake_bop: Path) -> None:
    sampling = RegionSamplingConfig(batch_size=64, augment=AugmentConfig(rotation_deg=45.0, scale_range=(0.8, 1.0)))
    pool = region_pool(fake_bop, "bb8", sampling)
    margin = crop_margin_px(pool.side_px, sampling)
    half = pool.side_px / 2 / 0.8 * np.sqrt(2) + sampling.shift_fraction * pool.side_px  # the worst case
    assert margin == pytest.approx(half, abs=1.0)
    ds = BopDataset(fake_bop, "train")
    boxes = [i.bbox_visib for f in ds.frames() for i in f.instances]
    W, H = WH
    for crop, c, (x, y, w, h) in zip(pool.frames.crops, pool.centres, boxes, strict=True):
        x0, y0, x1, y1 = crop.box_xyxy  # the visible box in crop px
        np.testing.assert_allclose(c, [(x0 + x1) / 2, (y0 + y1) / 2])  # its centre, gt_region's x + w / 2
        # the crop reaches the margin beyond the visible box on every side, unless the image ends first
        assert (x0, y0) == (min(margin, x), min(margin, y))
        crop_h, crop_w = crop.mask_visib.shape
        assert (crop_w - x1, crop_h - y1) == (min(margin, W - x - w), min(margin, H - y - h))


def test_region_batches_stream_from_workers(fake_bop: Path) -> None:
    cfg = preset("cpm")
    sampling = RegionSamplingConfig(batch_size=4)
    data = RegionBatches(region_pool(fake_bop, "cpm", sampling), cfg, sampling, seed=0)
    batches = iter(DataLoader(data, batch_size=None, num_workers=0))
    a, b = next(batches), next(batches)
    assert a["inputs"].shape == (4, 3, 64, 64)
    assert a["targets"].shape == (4, 8, 16, 16)
    assert a["corners_uv"].shape == (4, 8, 2)
    assert not torch.equal(a["inputs"], b["inputs"])
    resumed = next(iter(RegionBatches(data.pool, cfg, sampling, seed=0, start_iteration=5)))
    assert not torch.equal(resumed["inputs"], a["inputs"])  # a resumed run does not replay its batches
