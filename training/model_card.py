"""The model card (``README.md``) ``patchpose fit`` writes beside the model it made.

Everything in it is read from the run's own records: the prepared mesh's summary, the recipe as run
(scaled to the budget), the calibration's ``rescale.json``, the evaluations' ``metrics.json`` and the
steps' wall times, so the card says what was measured, not what was hoped.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from training.duration import format_duration
from training.recipe import Recipe


def _rate(v: Any) -> str:
    return "–" if v is None else f"{v:.3f}"


def _px(summary: Mapping[str, Any]) -> str:
    errors = summary.get("errors") or {}
    med = (errors.get("proj_2d_px") or {}).get("median")
    return "–" if med is None else f"{med:.1f} px"


def card_text(
    name: str,
    recipe: Recipe,
    scale: float,
    mesh: Mapping[str, Any],
    rescale: Mapping[str, Any] | None,
    evaluations: Sequence[tuple[str, str, Mapping[str, Any]]],
    seconds: Mapping[str, float],
    command: str,
    not_calibrated: str | None = None,
) -> str:
    """The card's Markdown. ``evaluations``: ``(test set, dataset/split, metrics.json summary)``."""
    lines = [f"# {name}", ""]
    lines += [
        f"The patch network for `{name}`, made by `patchpose fit` with the recipe `{recipe.name}`"
        + (f" scaled to {scale:.3f} of its iterations and renders" if scale < 1 else " as written")
        + f" ({len(recipe.phases)} phases, {recipe.total_iterations()} iterations), "
        f"in {format_duration(sum(seconds.values()))} of wall time.",
        "",
        "## The object and the model",
        "",
        f"- Mesh `{mesh['file']}` (from `{mesh['source']}`): {mesh['units']}; extents "
        f"{' × '.join(f'{e:.1f}' for e in mesh['extents_mm'])} mm, diameter {mesh['diameter_mm']:.1f} mm; "
        f"{'UV texture' if mesh['textured'] else 'vertex colours'}.",
        f"- Symmetry: {mesh['symmetry']} ({mesh['suggestion']}).",
        f"- Network: the `{recipe.preset}` preset, FC {' × '.join(map(str, recipe.phases[-1].fc_sizes))}, "
        f"σ = {recipe.phases[-1].sigma_px:g} px, batch {recipe.batch_size}, seed {recipe.seed}.",
    ]
    if rescale is not None and not_calibrated is None:
        r = rescale["rescale"]
        noise = " ".join(f"{e:.1f}" for e in rescale["corner_noise"]["median_error_px"])
        lines.append(
            f"- Calibration ({r['n_images']} renders of `{r['measured_on']}`): the rescaled pass zooms to "
            f"{r['distance_mm']:.0f} mm and divides out a depth bias of {100 * r['depth_bias']:+.1f} %; corner noise "
            f"by depth rank {noise} px (farthest first)."
        )
    if not_calibrated is not None:
        lines.append(
            f"- **Not calibrated**: {not_calibrated}. The service runs it without the rescaled pass and the "
            "weighted corners."
        )
    lines += [
        "",
        "## Data",
        "",
        "| set | renders | occluded | seed | first scene | distance (mm) |",
        "|---|---:|---|---:|---:|---|",
    ]
    for rs in recipe.renders:
        lines.append(
            f"| train `{rs.name}` | {rs.num_images} | {rs.occlusion[0]:g}–{rs.occlusion[1]:g} | {rs.seed} | "
            f"{rs.first_scene} | {rs.distance_mm[0]:g}–{rs.distance_mm[1]:g} |"
        )
    lines.append(f"| validation | {recipe.validation.num_images} | none | {recipe.validation.seed} | | |")
    lines.append(f"| calibration | {recipe.calibration.num_images} | none | {recipe.calibration.seed} | | |")
    for t in recipe.tests:
        lines.append(
            f"| test `{t.name}` (test pool) | {t.num_images} | {t.occlusion[0]:g}–{t.occlusion[1]:g} | {t.seed} | | |"
        )
    lines += [
        "",
        "## Training phases",
        "",
        "| phase | iterations | starts from | renders | lr, warm-up | σ | rotation | FC | wall time | note |",
        "|---:|---:|---|---:|---|---:|---:|---|---:|---|",
    ]
    for k, p in enumerate(recipe.phases):
        start = "scratch" if p.init == "scratch" else f"phase {k}"
        wall = seconds.get(f"train:{k + 1}")
        lines.append(
            f"| {k + 1} | {p.iterations} | {start} | {recipe.phase_frames(k)} | {p.lr:g}, {p.warmup} "
            f"| {p.sigma_px:g} px | ±{p.rotation_deg:g}° | {p.fc_sizes[0]} × {p.fc_sizes[1]} | "
            f"{'–' if wall is None else format_duration(wall)} | {p.note} |"
        )
    lines += [
        "",
        "## Numbers",
        "",
        "The service's default pipeline, detection in the loop, 64 patches, on held-out renders of the test pool:",
        "",
        "| set | images | 2D < 5 px | AD{D\\|I} < 10 % | AUC ADD(-S) | AR (BOP 2019) | median 2D | detected |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, where, s in evaluations:
        lines.append(
            f"| {label} (`{where}`) | {s['n_instances']} | {_rate(s.get('proj_2d_5px'))} | "
            f"{_rate(s.get('add_adi_10pct'))} | {_rate(s.get('auc_add_adi_10cm'))} | {_rate(s.get('ar'))} | "
            f"{_px(s)} | {_rate(s.get('detection_rate'))} |"
        )
    if not evaluations:
        lines.append("| (the recipe has no test sets) | | | | | | | |")
    lines += [
        "",
        "## Reproduce",
        "",
        "```sh",
        command,
        "```",
        "",
        "The recipe as run is `recipe.toml` beside this card; the training logs of every phase are "
        "`train_log.csv` and `val_log.jsonl` (a `phase` column / key), the phases' arguments `config.json`.",
        "",
        "## Known limits",
        "",
        "- Only synthetic renders are measured: trained at the renders' distances and the LineMOD camera; other "
        "distances, cameras and real images are unmeasured.",
        "- The numbers above are on test sets of the sizes listed: small sets move by several points between seeds.",
    ]
    return "\n".join(lines) + "\n"


def read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(Path(path).read_text()) if Path(path).is_file() else None
