"""The pipeline's preset and overrides on a command line (``patchpose eval``, the benchmarks).

``--preset`` names a :data:`service.pipeline.config.PRESETS` entry (default ``default``, what the service runs);
every other flag defaults to "the preset's" and replaces one field (:class:`service.pipeline.config.Overrides`);
``--refine-set`` replaces any field of the refinement's settings last, and ``warp_subpixel=N`` there picks the
research distance field (:mod:`training.research.refine_settings`).
"""

from __future__ import annotations

import argparse
import dataclasses

from service.pipeline.config import PRESETS, Overrides, PipelineConfig, preset
from training.research.refine_settings import refine_settings

BOOL = argparse.BooleanOptionalAction
PRESET = "default: the preset's"


def scales_arg(text: str) -> tuple[float, ...]:
    """``"1,0.5"`` -> ``(1.0, 0.5)``; ``argparse.ArgumentTypeError`` for anything else."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated scales such as 1,0.5, got {text!r}") from None


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """``--preset`` and the overrides of module docstring."""
    p.add_argument("--preset", default="default", choices=sorted(PRESETS), help="pipeline preset (default: default)")
    p.add_argument(
        "--detect-candidates", type=int, metavar="N", help=f"detections posed before the best kept ({PRESET})"
    )
    p.add_argument(
        "--detect-scales", type=scales_arg, metavar="S,S,...",
        help=f"the detection pyramid's image scales, e.g. 1,0.5 ({PRESET})",
    )  # fmt: skip
    p.add_argument("--rescale", action=BOOL, help=f"the calibrated rescaled pass ({PRESET})")
    p.add_argument("--weighted-pnp", action=BOOL, help=f"corners weighted by their calibrated noise ({PRESET})")
    p.add_argument("--refine", action=BOOL, help=f"the silhouette refinement, models with a mesh ({PRESET})")
    p.add_argument("--refine-rotation", action=BOOL, help=f"the refinement's rotation search ({PRESET})")
    p.add_argument("--refine-rotation-rounds", type=int, metavar="N", help=f"rounds of the rotation search ({PRESET})")
    p.add_argument("--refine-parts", action=BOOL, help=f"the refinement scores the mesh's parts ({PRESET})")
    p.add_argument(
        "--refine-set", default="", metavar="NAME=VALUE,...",
        help="fields of service.refinement.config.RefineConfig replaced (Python literals, after the flags above), "
        "and warp_subpixel=N (training.research.subpixel)",
    )  # fmt: skip


def pipeline_from_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[PipelineConfig, int]:
    """The pipeline the parsed ``args`` ask for and the ``warp_subpixel`` factor (1: the service's distances);
    ``p.error`` for invalid values."""
    overrides = Overrides(
        detect_candidates=args.detect_candidates,
        detect_scales=args.detect_scales,
        rescale=args.rescale,
        weighted_pnp=args.weighted_pnp,
        refine=args.refine,
        refine_rotation=args.refine_rotation,
        refine_rotation_rounds=args.refine_rotation_rounds,
        refine_parts=args.refine_parts,
    )
    try:
        config = overrides.apply(preset(args.preset))
        refine, warp_subpixel = refine_settings(config.refine_config, args.refine_set)
    except ValueError as exc:
        p.error(str(exc))
    return dataclasses.replace(config, refine_config=refine), warp_subpixel
