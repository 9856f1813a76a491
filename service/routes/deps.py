"""What route handlers take from the app: its settings, metrics and model registry."""

from __future__ import annotations

from typing import TYPE_CHECKING

from fastapi import Request

from service.settings import Settings
from service.telemetry import Metrics

if TYPE_CHECKING:
    from service.app import ModelRegistry


def registry_of(request: Request) -> ModelRegistry:
    registry: ModelRegistry = request.app.state.registry
    return registry


def settings_of(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def metrics_of(request: Request) -> Metrics:
    metrics: Metrics = request.app.state.metrics
    return metrics
