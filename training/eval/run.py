"""The frame loop of ``patchpose eval``: every model run on every frame of the split that shows its object.

Each model's estimator (:mod:`training.eval.estimators`) gets the frame's ``K`` and detection in the loop (or,
for ablations, the ground-truth region, :attr:`training.eval.config.EvalConfig.gt_region`). With detection in
the loop it is asked for as many poses as the frame has instances of the object (one in LineMOD, LM-O, YCB-V),
which are then matched to the instances and scored (:mod:`training.eval.scoring`; VSD on depth renders,
:mod:`training.eval.vsd`). The results' ``time`` of an image is the sum of every estimator call on it, all models
together (the BOP convention: one run time per image, :mod:`training.eval.results_csv`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from service.pipeline.estimator import PoseEstimator
from service.pipeline.types import PoseResult, Region
from service.sampling import NoLatticePointError
from training import metrics
from training.baselines.runtime import HolisticEstimator
from training.bop import BopDataset, Frame, GtInstance
from training.eval.config import SAMPLINGS, EvalConfig
from training.eval.errors import EvaluationError
from training.eval.estimators import EvalModel, load_models, patch_estimator
from training.eval.report import Evaluation, assemble_evaluation, write_evaluation
from training.eval.results_csv import ResultRow
from training.eval.scoring import (
    IDENTITY,
    Bop19Frame,
    InstanceResult,
    bop_symmetries,
    gt_region,
    is_visible,
    match_poses,
    model_points,
    score_instance,
    symmetry_transforms,
)
from training.eval.vsd import DepthRenderer
from training.research.sampling import GivenCentres, mask_centres
from training.sensor import apply_sensor


def frame_seed(seed: int, frame: Frame) -> int:
    """A sampling seed for one frame, independent of which other frames are evaluated."""
    return int(np.random.SeedSequence([seed, frame.scene_id, frame.im_id]).generate_state(1)[0])


def sensor_image(image_rgb: NDArray[np.uint8], frame: Frame, config: EvalConfig) -> NDArray[np.uint8]:
    """The frame's image ``(H, W, 3)`` uint8 as ``patchpose eval`` poses it: through ``config.sensor``'s effects
    (:func:`training.sensor.apply_sensor`) with the frame's own draw, seeded by ``(sensor_seed, scene_id, im_id)``
    so that it does not depend on which other frames are evaluated; unchanged without effects."""
    if not config.sensor:
        return image_rgb
    rng = np.random.default_rng([config.sensor_seed, frame.scene_id, frame.im_id])
    return apply_sensor(image_rgb, rng, config.sensor)


def gt_region_poses(
    estimator: PoseEstimator,
    dataset: BopDataset,
    num_patches: int | None = None,
    seed: int = 0,
    limit: int | None = None,
    progress: bool = False,
) -> Iterator[tuple[Frame, GtInstance, PoseResult | None]]:
    """The estimator's pose (``None`` where it finds none) in the ground-truth region of each visible instance of
    its object in the first ``limit`` frames: the pose stage alone, with the frame's seed (:func:`frame_seed`)."""
    meta = estimator.meta
    for frame in tqdm(dataset.frames()[:limit], desc=meta.name, unit="img", disable=not progress):
        mine = [inst for inst in frame.instances if inst.obj_id == meta.obj_id and is_visible(inst)]
        if not mine:
            continue
        image = dataset.rgb(frame)
        for inst in mine:
            region = gt_region(inst, meta.region_size_px)
            poses, _ = estimator.estimate(
                image, frame.K, region=region, num_patches=num_patches, seed=frame_seed(seed, frame)
            )
            yield frame, inst, poses[0] if poses else None


def evaluate_frame(
    model: EvalModel,
    frame: Frame,
    image_rgb: NDArray[np.uint8],
    pts: NDArray[np.float64],
    diameter_mm: float,
    config: EvalConfig,
    transforms: NDArray[np.float64] = IDENTITY,
    mask_visib: Callable[[int], NDArray[np.bool_]] | None = None,
    bop: Bop19Frame | None = None,
) -> tuple[list[InstanceResult], list[ResultRow], float]:
    """Run ``model`` on one frame and score every instance of its object in it.

    With ``config.gt_region`` each instance gets its own call on its region; an instance without visible
    pixels then has no region and is a failure without a call. ``config.sampling == "mask"`` needs
    ``mask_visib``, which loads the visible mask (H, W) of instance ``k`` of ``frame.instances`` (asked only
    for the visible instances of the model's object); an instance whose mask holds no lattice point inside
    its region is then a failure without a call. ``bop``: the frame's inputs of the BOP 2019 errors (default:
    no symmetry, the image's width, no VSD).

    Returns:
        The instance results, the results rows (``time_s``: the sum of this model's calls on the frame) and
        that sum in seconds (0 without a call).
    """
    bop = bop or Bop19Frame(image_width_px=int(image_rgb.shape[1]))
    mine = [k for k, inst in enumerate(frame.instances) if inst.obj_id == model.meta.obj_id]
    instances = [frame.instances[k] for k in mine]
    seed = frame_seed(config.seed, frame)
    oracle = config.sampling == "mask"
    if oracle and config.gt_region and mask_visib is None:
        raise EvaluationError("mask sampling needs the instances' visible masks")
    results: list[InstanceResult] = []
    rows: list[ResultRow] = []
    calls: list[tuple[list[GtInstance], Region | None, int, NDArray[np.int64] | None]] = [
        (instances, None, len(instances), None)
    ]
    if config.gt_region:
        calls = []
        for k in mine:
            inst = frame.instances[k]
            region = gt_region(inst, model.meta.region_size_px) if is_visible(inst) else None
            centres = None
            if region is not None and oracle and mask_visib is not None:
                centres = oracle_centres(model, mask_visib(k), region, config.num_patches, [seed, k])
            if region is None or (oracle and centres is None):
                results.append(score_instance(model, frame, inst, None, pts, diameter_mm, None, None, bop=bop))
            else:
                calls.append(([inst], region, 1, centres))
    total_s = 0.0
    for targets, region, max_instances, centres in calls:
        estimate = (
            model.estimator.estimate
            if centres is None
            else partial(patch_estimator(model).estimate, sampler=GivenCentres(centres))
        )
        start = time.perf_counter()
        poses, timings = estimate(
            image_rgb,
            K=frame.K,
            region=region,
            num_patches=config.num_patches,
            seed=seed,
            max_instances=max_instances,
        )
        elapsed = time.perf_counter() - start
        total_s += elapsed
        obj_id = model.meta.obj_id
        rows += [ResultRow(frame.scene_id, frame.im_id, obj_id, p.score, p.R_m2c, p.t_m2c, 0.0) for p in poses]
        assigned = match_poses(poses, targets, model.symmetric, pts)
        results += [
            score_instance(model, frame, inst, pose, pts, diameter_mm, elapsed, timings, transforms, bop)
            for inst, pose in zip(targets, assigned, strict=True)
        ]
    return results, [replace(r, time_s=total_s) for r in rows], total_s


def oracle_centres(
    model: EvalModel, mask_visib: NDArray[np.bool_], region: Region, num: int, seed: Sequence[int]
) -> NDArray[np.int64] | None:
    """``num`` patch centres (num, 2) px on the visible mask (H, W) inside ``region``
    (:func:`training.research.sampling.mask_centres`); ``None`` when no lattice point of the mask lies in the
    region."""
    box = (
        slice(max(region.y, 0), max(region.y + region.h, 0)),
        slice(max(region.x, 0), max(region.x + region.w, 0)),
    )
    inside = np.zeros_like(mask_visib, dtype=bool)
    inside[box] = mask_visib[box]
    try:
        return mask_centres(inside, num, patch_estimator(model).grid, np.random.default_rng(list(seed)))
    except NoLatticePointError:
        return None


def evaluate_models(dataset: BopDataset, models: Sequence[EvalModel], config: EvalConfig) -> Evaluation:
    """Run every model on the frames of ``dataset`` that show its object and score the poses.

    Every results row of an image carries the image's run time: the sum of all models' estimator calls on it.
    With ``config.vsd`` the frames with a depth image get VSD errors (depth renders, :mod:`training.eval.vsd`).
    """
    if not models:
        raise EvaluationError("no models to evaluate")
    if config.sampling not in SAMPLINGS:
        raise EvaluationError(f"sampling must be one of {SAMPLINGS}, got {config.sampling!r}")
    if config.sampling == "mask":
        if not config.gt_region:
            raise EvaluationError("mask sampling is an oracle on the ground-truth region: it needs gt_region")
        for m in models:
            patch_estimator(m)
    names = [m.meta.name for m in models]
    if len(set(names)) != len(names):
        raise EvaluationError(f"model names must be unique, got {names}")
    for m in models:
        if m.meta.obj_id not in dataset.models_info:
            raise EvaluationError(f"model {m.meta.name!r}: object {m.meta.obj_id} is not in the dataset's models")
        if not config.gt_region and isinstance(m.estimator, HolisticEstimator) and m.estimator.detector is None:
            raise EvaluationError(
                f"model {m.meta.name!r} is a holistic baseline without a detector: evaluate it with --gt-region, "
                "or load it with a detector_models_dir holding the object's patch network"
            )
    pts = {m.meta.obj_id: model_points(dataset.model_path(m.meta.obj_id), config.max_model_points) for m in models}
    symmetries = {m.meta.name: symmetry_transforms(dataset, m.meta.obj_id) if m.symmetric else IDENTITY for m in models}
    bop_syms = {m.meta.obj_id: bop_symmetries(dataset, m.meta.obj_id) for m in models}
    renderer = DepthRenderer(dataset) if config.vsd else None
    try:
        results, rows = _frame_loop(dataset, models, config, pts, symmetries, bop_syms, renderer)
    finally:
        if renderer is not None:
            renderer.release()
    counts = {obj_id: len(p) for obj_id, p in pts.items()}
    return assemble_evaluation(dataset, models, config, results, rows, counts)


def _frame_loop(
    dataset: BopDataset,
    models: Sequence[EvalModel],
    config: EvalConfig,
    pts: dict[int, NDArray[np.float64]],
    symmetries: dict[str, NDArray[np.float64]],
    bop_syms: dict[int, NDArray[np.float64]],
    renderer: DepthRenderer | None,
) -> tuple[list[InstanceResult], list[ResultRow]]:
    """:func:`evaluate_models`'s loop over the frames: the instance results and the rows, each image's rows
    carrying the sum of its calls."""
    all_frames = dataset.frames()
    frames_of = {
        m.meta.name: [f for f in all_frames if any(i.obj_id == m.meta.obj_id for i in f.instances)][: config.limit]
        for m in models
    }
    todo = sorted({(f.scene_id, f.im_id): f for fs in frames_of.values() for f in fs}.items())
    wanted = {name: {(f.scene_id, f.im_id) for f in fs} for name, fs in frames_of.items()}
    results: list[InstanceResult] = []
    rows: list[ResultRow] = []
    n_posed = n_px5 = 0
    bar = tqdm(todo, desc=f"eval {config.split}", unit="img", disable=not config.progress)
    for key, frame in bar:
        image = sensor_image(dataset.rgb(frame), frame, config)
        image_rows: list[ResultRow] = []
        image_s = 0.0
        for m in models:
            if key in wanted[m.meta.name]:
                obj_id = m.meta.obj_id
                diameter = dataset.models_info[obj_id].diameter_mm
                vsd = None if renderer is None else renderer.frame_errors(frame, obj_id, diameter)
                bop = Bop19Frame(bop_syms[obj_id], int(image.shape[1]), vsd)
                res, rws, seconds = evaluate_frame(
                    m,
                    frame,
                    image,
                    pts[obj_id],
                    diameter,
                    config,
                    symmetries[m.meta.name],
                    partial(dataset.mask_visib, frame),
                    bop,
                )
                results += res
                image_rows += rws
                image_s += seconds
                n_posed += sum(r.pose is not None for r in res)
                n_px5 += sum(r.proj_2d_px < metrics.PROJ_2D_THRESHOLD_PX for r in res)
        rows += [replace(r, time_s=image_s) for r in image_rows]
        bar.set_postfix(poses=f"{n_posed}/{len(results)}", px5=f"{n_px5 / max(1, len(results)):.2f}")
    return results, rows


def evaluate_split(
    dataset_root: Path,
    models_dir: Path,
    out_dir: Path | None = None,
    config: EvalConfig = EvalConfig(),
    detector_models_dir: Path | None = None,
) -> dict[str, Any]:
    """Evaluate the models of ``models_dir`` on ``dataset_root``'s split; writes the outputs when ``out_dir``.

    ``detector_models_dir``: where holistic baselines find their detector
    (:func:`training.eval.estimators.load_models`). Returns the ``metrics.json`` content.
    """
    components = config.rules.components()
    models = load_models(models_dir, config.objects, config.pipeline, detector_models_dir, components)
    evaluation = evaluate_models(BopDataset(Path(dataset_root), config.split), models, config)
    if out_dir is not None:
        write_evaluation(evaluation, out_dir)
    return evaluation.metrics
