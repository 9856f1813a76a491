"""``name=value,...`` overrides of the silhouette refinement's settings (``patchpose eval --refine-set``)."""

from __future__ import annotations

import ast
import dataclasses
import re
from typing import Any

from service.refinement.config import RefineConfig

WARP_SUBPIXEL = "warp_subpixel"
"""The one override that is not a :class:`RefineConfig` field: the factor of :mod:`training.research.subpixel`."""


def parse_literals(overrides: str) -> dict[str, Any]:
    """``name=value,...`` -> ``{name: value}``, each value a Python literal (commas inside a tuple stay);
    ``ValueError`` for a value that is no literal."""
    fields: dict[str, Any] = {}
    for item in re.split(r",\s*(?=\w+\s*=)", overrides.strip()):
        name, _, value = item.partition("=")
        try:
            fields[name.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError) as exc:
            raise ValueError(f"refine setting {item!r}: the value is no Python literal") from exc
    return fields


def refine_settings(config: RefineConfig, overrides: str) -> tuple[RefineConfig, int]:
    """:func:`config_with` of ``overrides`` less ``warp_subpixel=N``, and ``N`` (1, the pixel's distances, when not
    named); ``ValueError`` as :func:`config_with`, or for ``N`` that is not an integer ``>= 1``."""
    if overrides.strip() in ("", "default"):
        return config, 1
    fields = parse_literals(overrides)
    factor = fields.pop(WARP_SUBPIXEL, 1)
    if not isinstance(factor, int) or isinstance(factor, bool) or factor < 1:
        raise ValueError(f"{WARP_SUBPIXEL} must be an integer >= 1, got {factor!r}")
    rest = ",".join(f"{k}={v!r}" for k, v in fields.items())
    return config_with(config, rest), factor


def config_with(config: RefineConfig, overrides: str) -> RefineConfig:
    """``config`` with the fields ``overrides`` names replaced: ``name=value,...``, each value a Python literal (tuples
    included); ``""`` or ``"default"``: ``config`` itself. ``ValueError`` for an unknown field, a value that is no
    literal, or one the config's own checks refuse (of the wrong kind too)."""
    if overrides.strip() in ("", "default"):
        return config
    fields = parse_literals(overrides)
    unknown = sorted(set(fields) - {f.name for f in dataclasses.fields(RefineConfig)})
    if unknown:
        raise ValueError(f"unknown refine settings {unknown}")
    try:
        return dataclasses.replace(config, **fields)
    except TypeError as exc:  # a literal of the wrong kind, e.g. None where the checks compare numbers
        raise ValueError(f"invalid refine config {fields}: {exc}") from exc
