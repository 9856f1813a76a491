"""The app factory and its lifespan: load, warm up and serve every model under the models directory.

At start-up the lifespan starts a loader thread, so ``/health/live`` answers while models load; each
``models/<name>/model.onnx`` is loaded and checked against its metadata (:class:`OnnxModel`), warmed
up, and gets its own :class:`DynamicBatcher` and a :class:`PoseEstimator` whose ``predict`` submits
to that batcher. ``/health/ready`` turns 200 only once every model is loaded and warm; if any model
fails to load, none is served and ``/health/ready`` says why (503).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from service.batching import DynamicBatcher
from service.errors import NotReadyError, UnknownObjectError, install_error_handler
from service.estimator import CalibrationMismatchError, EstimatorConfig, PoseEstimator
from service.model import ModelLoadError, OnnxModel, find_model_files
from service.refine import RefineConfig
from service.routes import health, metrics, models, pose
from service.schemas import PoseJSONRequest
from service.settings import Settings
from service.telemetry import Metrics, MetricsMiddleware

log = logging.getLogger(__name__)

API_DESCRIPTION = """\
6-DoF object pose from a single RGB image, robust to partial occlusion (patch heatmaps, Oberweger et
al., ECCV 2018). Poses map model to camera coordinates in the OpenCV camera frame; translations are
in millimetres, image coordinates in pixels, quaternions scalar first (w, x, y, z).
"""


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
                batcher = DynamicBatcher(
                    model.predict, s.batching(), name=name, on_batch=self.metrics.batch_observer(name)
                )
                self.metrics.track_queue(name, queue_depth(batcher))
                config = EstimatorConfig(
                    num_patches=s.default_num_patches,
                    max_instances=s.default_max_instances,
                    rescale=s.rescale,
                    weighted_pnp=s.weighted_pnp,
                    detect_candidates=s.detect_candidates,
                    aggregation=s.aggregation,
                    refine=s.refine,
                    refine_config=RefineConfig(
                        rotation=s.refine_rotation, rotation_rounds=s.refine_rotation_rounds, parts=s.refine_parts
                    ),
                ).for_model(model.meta)
                try:
                    mesh = model.load_mesh() if config.refine else None
                    estimator = PoseEstimator(model.meta, batcher, config, mesh)
                except CalibrationMismatchError as exc:
                    batcher.close()
                    raise ModelLoadError(f"{path}: {exc}") from exc
                except ModelLoadError:
                    batcher.close()
                    raise
                served[name] = ServedModel(model, batcher, estimator)
                log.info(
                    "loaded %s from %s (aggregation: %s, rescaled pass: %s, weighted corners: %s, refinement: %s)",
                    name,
                    path,
                    config.aggregation,
                    "on" if config.rescale else "off",
                    "on" if config.weighted_pnp else "off",
                    "on" if config.refine else "off",
                )
        except ModelLoadError:
            for m in served.values():
                m.batcher.close()
            raise
        return served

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


def openapi_with_schemas(app: FastAPI, extra: tuple[type[BaseModel], ...]) -> Callable[[], dict[str, Any]]:
    """``app.openapi`` that also lists ``extra`` models (used by hand-written request bodies) in components."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in extra:
            js = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, definition in js.pop("$defs", {}).items():
                components.setdefault(name, definition)
            components.setdefault(model.__name__, js)
        app.openapi_schema = schema
        return schema

    return openapi


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service: every model under ``settings.models_dir``, loaded when the app starts."""
    s = settings or Settings()
    metrics_ = Metrics()
    registry = ModelRegistry(s, metrics_)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loader = threading.Thread(target=registry.load, name="model-loader", daemon=True)
        loader.start()
        try:
            yield
        finally:
            loader.join()
            registry.close()

    app = FastAPI(title="patchpose", version="0.1.0", description=API_DESCRIPTION, lifespan=lifespan)
    app.state.settings = s
    app.state.metrics = metrics_
    app.state.registry = registry
    install_error_handler(app, s.retry_after_s)
    app.add_middleware(MetricsMiddleware, metrics=metrics_)
    for module in (pose, models, health, metrics):
        app.include_router(module.router)
    app.openapi = openapi_with_schemas(app, (PoseJSONRequest,))  # type: ignore[method-assign]
    return app
