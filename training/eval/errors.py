"""The error of an evaluation that cannot run."""

from __future__ import annotations


class EvaluationError(RuntimeError):
    """The models and the dataset cannot be evaluated together (unknown object, missing model, ...)."""
