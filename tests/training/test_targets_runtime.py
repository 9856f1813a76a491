"""Training targets through the runtime: what the network is trained to output, aggregated by the service's
code, must give back the ground-truth pose (the training <-> runtime contract: grid transform, patch
footprint, accumulation, peaks, PnP)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.geometry import bbox_corners, project, rotation_angle_deg
from service.grid import Canvas, HeatmapGrid
from service.heatmaps import MEAN, find_peaks
from service.pnp import solve_pnp
from service.sampling import random_centres
from tests.training.fake_bop import OBJ_ID, SIZE_MM, write_fake_bop
from training.bop import BopDataset
from training.targets import mask_overlap_fraction, patch_targets

PATCH = 32
GRID = HeatmapGrid(64, 64, 4)


@pytest.mark.parametrize("sigma_px", [4.0, 16.0])
def test_targets_aggregated_by_the_runtime_recover_the_pose(tmp_path: Path, sigma_px: float) -> None:
    ds = BopDataset(write_fake_bop(tmp_path, n_train=1, n_test=3), "test")
    corners_3d = bbox_corners(-SIZE_MM / 2, SIZE_MM / 2)
    rng = np.random.default_rng(0)
    for k, frame in enumerate(ds.frames()):
        inst = frame.instances[0]
        assert inst.obj_id == OBJ_ID
        mask = ds.mask_visib(frame, 0)
        h, w = mask.shape
        x, y, bw, bh = inst.bbox_visib
        centres = random_centres((x - 16, y - 16, bw + 32, bh + 32), (w, h), 64, GRID, rng)
        on_object = mask_overlap_fraction(mask, centres, PATCH) > 0
        assert on_object.any()  # both kinds of patch are in the sample
        assert not on_object.all()
        corners_2d = project(corners_3d, frame.K, inst.R_m2c, inst.t_m2c)
        hm = patch_targets(centres, corners_2d, on_object, GRID, sigma_px)
        canvas = Canvas.covering(centres, GRID)
        peaks = find_peaks(MEAN(hm, canvas.placement(centres, GRID), canvas.shape), canvas)
        np.testing.assert_allclose(peaks.xy, corners_2d, atol=0.05)
        pose = solve_pnp(corners_3d, peaks.xy, frame.K, seed=k)
        assert rotation_angle_deg(pose.R_m2c, inst.R_m2c) < 0.1
        np.testing.assert_allclose(pose.t_m2c, inst.t_m2c, atol=0.5)
