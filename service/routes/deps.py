"""What route handlers take from the app: its settings, metrics, model registry, engine, lifecycle, body budget."""

from __future__ import annotations

from fastapi import Request

from service.engine import Engine
from service.lifecycle import Lifecycle
from service.registry import ModelRegistry
from service.routes.body import BodyBudget
from service.settings import Settings
from service.telemetry import Metrics


def registry_of(request: Request) -> ModelRegistry:
    registry: ModelRegistry = request.app.state.registry
    return registry


def engine_of(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


def settings_of(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def metrics_of(request: Request) -> Metrics:
    metrics: Metrics = request.app.state.metrics
    return metrics


def lifecycle_of(request: Request) -> Lifecycle:
    lifecycle: Lifecycle = request.app.state.lifecycle
    return lifecycle


def budget_of(request: Request) -> BodyBudget:
    budget: BodyBudget = request.app.state.body_budget
    return budget
