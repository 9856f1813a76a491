"""The models one service process serves: loaded, checked and warmed up once, then read-only.

Each ``models/<name>/model.onnx`` is loaded and checked against its metadata (:class:`service.model.OnnxModel`),
warmed up, and gets its own :class:`service.batching.DynamicBatcher` and a
:class:`service.pipeline.estimator.PoseEstimator` whose ``predict`` submits to that batcher, configured by the
settings' pipeline (:meth:`service.settings.Settings.pipeline_config`, less what the model cannot run). If any
model fails to load, none is served and :meth:`ModelRegistry.require_ready` says why.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from service.batching import DynamicBatcher
from service.errors import NotReadyError, UnknownObjectError
from service.model import ModelLoadError, OnnxModel, find_model_files
from service.pipeline.estimator import CalibrationMismatchError, PoseEstimator
from service.settings import Settings
from service.telemetry import Metrics

log = logging.getLogger(__name__)


@dataclass
class ServedModel:
    """One model being served: the network, its batcher, the estimator running on that batcher."""

    model: OnnxModel
    batcher: DynamicBatcher
    estimator: PoseEstimator

    @property
    def name(self) -> str:
        return self.model.meta.name


class ModelRegistry:
    """The models of one app; :meth:`load` runs once (in the loader thread), then they are read-only."""

    def __init__(self, settings: Settings, metrics: Metrics) -> None:
        self.settings = settings
        self.metrics = metrics
        self.models: dict[str, ServedModel] = {}
        self.failure: str | None = None
        self._loaded = threading.Event()
        self._closed = False

    @property
    def ready(self) -> bool:
        return self._loaded.is_set() and self.failure is None and not self._closed

    def wait_loaded(self, timeout_s: float | None = None) -> bool:
        """Block until loading has finished (successfully or not); False on timeout."""
        return self._loaded.wait(timeout_s)

    def load(self) -> None:
        """Load, check and warm every model; on any failure serve none and record why."""
        try:
            self.models = self._load_all()
        except ModelLoadError as exc:
            log.error("model loading failed: %s", exc)
            self.failure = str(exc)
        else:
            self.metrics.models_ready.set(1)
            log.info("serving %d model(s): %s", len(self.models), ", ".join(self.models))
        finally:
            self._loaded.set()

    def _load_all(self) -> dict[str, ServedModel]:
        s = self.settings
        files = find_model_files(s.models_dir)
        if not files:
            raise ModelLoadError(f"no <name>/model.onnx under {s.models_dir.resolve()}")
        served: dict[str, ServedModel] = {}
        try:
            for path in files:
                model = self._load_one(path, served)
                served[model.name] = model
        except ModelLoadError:
            for m in served.values():
                m.batcher.close()
            raise
        return served

    def _load_one(self, path: Path, served: dict[str, ServedModel]) -> ServedModel:
        s = self.settings
        model = OnnxModel.load(path, intra_op_threads=s.intra_op_threads)
        name = model.meta.name
        if model.meta.family != "patch-heatmap":
            raise ModelLoadError(
                f"{path}: a {model.meta.family} network (a benchmark baseline) is not served; "
                "keep baselines out of the models directory"
            )
        if name in served:
            raise ModelLoadError(f"{path}: model name {name!r} is also used by {served[name].model.path}")
        model.warm_up(s.warmup_batch_sizes)
        batcher = DynamicBatcher(model.predict, s.batching(), name=name, on_batch=self.metrics.batch_observer(name))
        self.metrics.track_queue(name, queue_depth(batcher))
        config = s.pipeline_config().for_model(model.meta)
        try:
            mesh = model.load_mesh() if config.refine else None
            estimator = PoseEstimator(model.meta, batcher, config, mesh)
        except CalibrationMismatchError as exc:
            batcher.close()
            raise ModelLoadError(f"{path}: {exc}") from exc
        except ModelLoadError:
            batcher.close()
            raise
        log.info(
            "loaded %s from %s (pipeline %s: rescaled pass %s, weighted corners %s, refinement %s)",
            name,
            path,
            s.pipeline,
            "on" if config.rescale else "off",
            "on" if config.weighted_pnp else "off",
            "on" if config.refine else "off",
        )
        return ServedModel(model, batcher, estimator)

    def require_ready(self) -> dict[str, ServedModel]:
        """The served models; :class:`NotReadyError` (503) while loading, after a failure or when closing."""
        retry = self.settings.retry_after_s
        if self._closed:
            raise NotReadyError("the service is shutting down", retry_after_s=retry)
        if not self._loaded.is_set():
            raise NotReadyError("models are still loading", retry_after_s=retry)
        if self.failure is not None:
            raise NotReadyError(f"model loading failed: {self.failure}", retry_after_s=retry)
        return self.models

    def select(self, objects: list[str] | None) -> list[ServedModel]:
        """The models named in ``objects`` (all when ``None``), in the order asked; 404 for an unknown name."""
        models = self.require_ready()
        if objects is None:
            return list(models.values())
        unknown = [o for o in objects if o not in models]
        if unknown:
            raise UnknownObjectError(f"unknown object(s): {', '.join(unknown)}", unknown=unknown, known=sorted(models))
        return [models[o] for o in dict.fromkeys(objects)]

    def close(self) -> None:
        self._closed = True
        for m in self.models.values():
            m.batcher.close()


def queue_depth(batcher: DynamicBatcher) -> Callable[[], float]:
    return lambda: float(batcher.queued_patches)
