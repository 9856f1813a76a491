"""The models one service process serves: loaded, checked and warmed up once, then read-only.

Each ``models/<name>/model.onnx`` is loaded and checked against its metadata (:class:`service.model.OnnxModel`),
warmed up, and gets its own :class:`service.batching.DynamicBatcher` and a
:class:`service.pipeline.estimator.PoseEstimator` whose ``predict`` submits to that batcher (after checking the
current request's deadline, :func:`service.deadline.cancellable`), configured by the settings' pipeline
(:meth:`service.settings.Settings.pipeline_config`, less what the model cannot run).

Models are isolated: one that fails to load is recorded under its directory's name with the reason (the full
path only in the log; answers carry no absolute path, :func:`public_reason`) and every other model is served.
Readiness (:attr:`ModelRegistry.ready`) needs every model when ``ready_requires_all_models`` is set, else one.
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from service.batching import DynamicBatcher
from service.deadline import cancellable
from service.errors import ModelUnavailableError, NotReadyError, UnknownObjectError
from service.model import ModelLoadError, OnnxModel, find_model_files
from service.pipeline.estimator import PoseEstimator
from service.schemas import Quality
from service.settings import Settings
from service.telemetry import Metrics

log = logging.getLogger(__name__)

ABSOLUTE_PATH = re.compile(r"(?<![\w.~-])/(?:[^\s/:'\"]+/)*[^\s/:'\",)]+")
NO_MODELS = "no <name>/model.onnx under the models directory"


def public_reason(message: str, models_dir: Path) -> str:
    """``message`` with the models directory's paths made relative to it and any other absolute path elided."""
    root = Path(models_dir)
    for prefix in {str(root.resolve()), str(root.absolute()), str(root)}:
        if prefix not in ("", "."):
            message = message.replace(prefix.rstrip("/") + "/", "")
    return ABSOLUTE_PATH.sub("<path>", message)


@dataclass
class ServedModel:
    """One model being served: the network, its batcher, the estimator running on that batcher with the
    configured pipeline, and ``fast``, the paper's single pass on the same batcher (``quality=fast``)."""

    model: OnnxModel
    batcher: DynamicBatcher
    estimator: PoseEstimator
    fast: PoseEstimator

    def estimator_for(self, quality: Quality | None) -> PoseEstimator:
        """The estimator a request of ``quality`` runs (``None``: the configured pipeline)."""
        return self.fast if quality == "fast" else self.estimator

    @property
    def name(self) -> str:
        return self.model.meta.name


class ModelRegistry:
    """The models of one app; :meth:`load` runs once (in the loader thread), then they are read-only."""

    def __init__(self, settings: Settings, metrics: Metrics) -> None:
        self.settings = settings
        self.metrics = metrics
        self.models: dict[str, ServedModel] = {}
        self.failures: dict[str, str] = {}
        """Models that did not load, by directory name: the reason, without absolute paths."""
        self._loaded = threading.Event()
        self._closed = False
        metrics.models_ready.set_function(lambda: 1.0 if self.ready else 0.0)
        metrics.models_failed.set_function(lambda: float(len(self.failures)))

    @property
    def loaded(self) -> bool:
        """Whether loading has finished (whatever its outcome)."""
        return self._loaded.is_set()

    @property
    def ready(self) -> bool:
        """Loaded, serving at least one model, every one if ``ready_requires_all_models``, and not closed."""
        complete = not self.failures or not self.settings.ready_requires_all_models
        return self.loaded and bool(self.models) and complete and not self._closed

    def wait_loaded(self, timeout_s: float | None = None) -> bool:
        """Block until loading has finished (successfully or not); False on timeout."""
        return self._loaded.wait(timeout_s)

    def load(self) -> None:
        """Load, check and warm every model; a model that fails is recorded and skipped."""
        s = self.settings
        try:
            files = find_model_files(s.models_dir)
            if not files:
                log.error("no <name>/model.onnx under %s", Path(s.models_dir).resolve())
                self.failures["*"] = NO_MODELS
            for path in files:
                self._load_path(path)
        finally:
            self._loaded.set()
        if self.models:
            log.info("serving %d model(s): %s", len(self.models), ", ".join(self.models))

    def _load_path(self, path: Path) -> None:
        key = path.parent.name
        try:
            served = self._load_one(path)
        except ModelLoadError as exc:
            log.error("model %s (%s) failed to load: %s", key, path.resolve(), exc)
            self.failures[key] = public_reason(str(exc), self.settings.models_dir)
            return
        self.models[served.name] = served

    def _load_one(self, path: Path) -> ServedModel:
        s = self.settings
        model = OnnxModel.load(path, intra_op_threads=s.intra_op_threads)
        name = model.meta.name
        if model.meta.family != "patch-heatmap":
            raise ModelLoadError(
                f"{path}: a {model.meta.family} network (a benchmark baseline) is not served; "
                "keep baselines out of the models directory"
            )
        if name in self.models:
            raise ModelLoadError(f"{path}: model name {name!r} is also used by {self.models[name].model.path}")
        model.warm_up(s.warmup_batch_sizes)
        batcher = DynamicBatcher(model.predict, s.batching(), name=name, on_batch=self.metrics.batch_observer(name))
        config = s.pipeline_config().for_model(model.meta)
        try:
            mesh = model.load_mesh() if config.refine else None
            estimator = PoseEstimator(model.meta, cancellable(batcher), config, mesh)
            fast = PoseEstimator(model.meta, cancellable(batcher), s.fast_pipeline_config().for_model(model.meta))
        except ValueError as exc:  # a configuration the model cannot run (CalibrationMismatchError among them)
            batcher.close()
            raise ModelLoadError(f"{path}: {exc}") from exc
        except ModelLoadError:
            batcher.close()
            raise
        self.metrics.track_queue(name, queue_depth(batcher))
        log.info(
            "loaded %s from %s (pipeline %s: rescaled pass %s, weighted corners %s, refinement %s)",
            name,
            path,
            s.pipeline,
            "on" if config.rescale else "off",
            "on" if config.weighted_pnp else "off",
            "on" if config.refine else "off",
        )
        return ServedModel(model, batcher, estimator, fast)

    def _not_ready(self, message: str) -> NotReadyError:
        return NotReadyError(
            message, retry_after_s=self.settings.retry_after_s, models=sorted(self.models), failed=dict(self.failures)
        )

    def failure_summary(self) -> str:
        return "; ".join(f"{name}: {reason}" for name, reason in sorted(self.failures.items()))

    def require_serving(self) -> dict[str, ServedModel]:
        """The served models; :class:`NotReadyError` (503) while loading, when none loaded or when closing."""
        if self._closed:
            raise self._not_ready("the service is shutting down")
        if not self.loaded:
            raise self._not_ready("models are still loading")
        if not self.models:
            raise self._not_ready(f"no model is served: {self.failure_summary()}")
        return self.models

    def require_ready(self) -> dict[str, ServedModel]:
        """The served models if :attr:`ready`; else :class:`NotReadyError` (503) naming the models that failed."""
        models = self.require_serving()
        if not self.ready:
            raise self._not_ready(f"model(s) failed to load: {self.failure_summary()}")
        return models

    def select(self, objects: list[str] | None) -> list[ServedModel]:
        """The models named in ``objects`` (all served when ``None``), in the order asked; 404 for an unknown name,
        503 for one that failed to load."""
        models = self.require_serving()
        if objects is None:
            return list(models.values())
        broken = [o for o in objects if o not in models and o in self.failures]
        if broken:
            reasons = {o: self.failures[o] for o in broken}
            raise ModelUnavailableError(f"model(s) not loaded: {', '.join(broken)}", failed=reasons)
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
