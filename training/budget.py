"""A recipe scaled to a wall-time budget from measured throughput.

The cost of a recipe on a machine (:func:`estimate`) is the sum of its steps' costs: renders (all sets,
held-out ones included) at the measured seconds per image, each phase's iterations at the measured
seconds per iteration of its network width, the validations during training, the calibration, the
evaluation of the test sets and a fixed part (export, loading). The validation, calibration and
evaluation rates are estimates (:data:`VALIDATE_S_PER_IMAGE` and the like), not measured: what the
progress display shows as the remaining time follows the measured rates of the run itself.

:func:`plan_budget` scales the recipe by one factor ``s`` in (0, 1], the largest whose estimate fits the
budget (:func:`scale_recipe`): every phase's iterations and validation interval by ``s``; the training
renders by ``sqrt(s)`` (renders are cheap next to iterations, and more poses is what the bundled models'
later phases gained from); the held-out sets by ``s``, each kept at a minimum. A budget above the
recipe's cost runs the recipe as written: a budget never adds iterations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

from training.duration import format_duration, parse_duration
from training.recipe import HeldOut, Phase, Recipe, RenderSet, TestSet, scaled

VALIDATE_S_PER_IMAGE = 0.15
"""One validation image (ground-truth region, the torch network): about 40 images in 5 s on two cores."""
CALIBRATE_S_PER_IMAGE = 0.4
"""One calibration image: three passes of the estimator on its ground-truth region."""
EVAL_S_PER_IMAGE = 1.5
"""One test image through the service's default pipeline with detection (about 0.9 s) and the refinement."""
FIXED_S = 30.0
"""Export, loading datasets and models, writing the card."""
MIN_TRAIN_RENDERS = 4
MIN_VALIDATION = 10
MIN_MEASURED = 50
"""Calibration and test renders kept at least (or all of the recipe's, when fewer): a rate on fewer moves by
more than a few points."""
MIN_ITERATIONS = 2


class BudgetError(ValueError):
    """The budget is below what the recipe needs at its smallest scale."""


def width_key(fc_sizes: tuple[int, int]) -> str:
    """The key of :attr:`Throughput.train_s_per_iteration` for a network width."""
    return f"{fc_sizes[0]}x{fc_sizes[1]}"


@dataclass(frozen=True)
class Throughput:
    """What one step costs on this machine: measured (renders, iterations per width) and estimated."""

    render_s_per_image: float
    train_s_per_iteration: Mapping[str, float]
    validate_s_per_image: float = VALIDATE_S_PER_IMAGE
    calibrate_s_per_image: float = CALIBRATE_S_PER_IMAGE
    eval_s_per_image: float = EVAL_S_PER_IMAGE
    fixed_s: float = FIXED_S

    def iteration_s(self, phase: Phase) -> float:
        key = width_key(phase.fc_sizes)
        if key not in self.train_s_per_iteration:
            raise BudgetError(f"no measured throughput for the network width {key}")
        return self.train_s_per_iteration[key]


@dataclass(frozen=True)
class Estimate:
    """Seconds per part of a recipe's run (:func:`estimate`)."""

    render_s: float
    phases_s: tuple[float, ...]
    calibrate_s: float
    eval_s: float
    fixed_s: float

    @property
    def total_s(self) -> float:
        return self.render_s + sum(self.phases_s) + self.calibrate_s + self.eval_s + self.fixed_s


def validations(phase: Phase) -> int:
    """Validations in a phase: every ``val_every`` iterations and at the end."""
    return len(range(phase.val_every, phase.iterations, phase.val_every)) + 1


def estimate(recipe: Recipe, tp: Throughput) -> Estimate:
    """The recipe's cost on the machine that measured ``tp`` (module docstring)."""
    held_out = recipe.validation.num_images + recipe.calibration.num_images + sum(t.num_images for t in recipe.tests)
    images = sum(r.num_images for r in recipe.renders) + held_out
    phases = tuple(
        p.iterations * tp.iteration_s(p) + validations(p) * recipe.validation.num_images * tp.validate_s_per_image
        for p in recipe.phases
    )
    return Estimate(
        render_s=images * tp.render_s_per_image,
        phases_s=phases,
        calibrate_s=recipe.calibration.num_images * tp.calibrate_s_per_image,
        eval_s=sum(t.num_images for t in recipe.tests) * tp.eval_s_per_image,
        fixed_s=tp.fixed_s,
    )


def _count(n: int, s: float, minimum: int) -> int:
    return min(n, max(minimum, round(n * s)))


def scale_recipe(recipe: Recipe, s: float) -> Recipe:
    """The recipe scaled by ``s`` in [0, 1] (the module docstring's rule)."""
    if not 0.0 <= s <= 1.0:
        raise BudgetError(f"a scale is in [0, 1], got {s}")
    if s == 1.0:
        return recipe

    def phase(p: Phase) -> Phase:
        iterations = _count(p.iterations, s, MIN_ITERATIONS)
        return replace(
            p,
            iterations=iterations,
            warmup=min(p.warmup, max(1, round(p.warmup * s))),
            val_every=min(iterations, max(1, round(p.val_every * s))),
        )

    def render(r: RenderSet) -> RenderSet:
        return replace(r, num_images=_count(r.num_images, math.sqrt(s), MIN_TRAIN_RENDERS))

    def held(h: HeldOut, minimum: int) -> HeldOut:
        return replace(h, num_images=_count(h.num_images, s, minimum))

    def test(t: TestSet) -> TestSet:
        return replace(t, num_images=_count(t.num_images, s, MIN_MEASURED))

    return scaled(
        recipe,
        renders=tuple(render(r) for r in recipe.renders),
        phases=tuple(phase(p) for p in recipe.phases),
        validation=held(recipe.validation, MIN_VALIDATION),
        calibration=held(recipe.calibration, MIN_MEASURED),
        tests=tuple(test(t) for t in recipe.tests),
    )


@dataclass(frozen=True)
class Plan:
    """The recipe to run (scaled by ``scale``), its estimate and the unscaled recipe's."""

    recipe: Recipe
    scale: float
    estimate: Estimate
    full_estimate: Estimate
    budget_s: float | None


def plan_budget(recipe: Recipe, tp: Throughput, budget_s: float | None) -> Plan:
    """The largest scale of ``recipe`` whose estimate fits ``budget_s`` (``None``: the recipe as written)."""
    full = estimate(recipe, tp)
    if budget_s is None or full.total_s <= budget_s:
        return Plan(recipe, 1.0, full, full, budget_s)
    least = estimate(scale_recipe(recipe, 0.0), tp)
    if least.total_s > budget_s:
        raise BudgetError(
            f"a budget of {format_duration(budget_s)} is below the least recipe {recipe.name!r} needs on this machine "
            f"(about {format_duration(least.total_s)} at its smallest scale)"
        )
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = (lo + hi) / 2
        if estimate(scale_recipe(recipe, mid), tp).total_s <= budget_s:
            lo = mid
        else:
            hi = mid
    chosen = scale_recipe(recipe, lo)
    return Plan(chosen, lo, estimate(chosen, tp), full, budget_s)


def reference_applies(budget: str, plan: Plan) -> bool:
    """Whether a ``[[reference]]`` measured at ``budget`` (``"full"`` or a duration) describes ``plan``.

    ``"full"`` applies to the recipe run as written; a duration to a plan asked for with the same budget (its scale
    is this machine's, so the reference says what that budget reached on the machine that measured it).
    """
    if budget == "full":
        return plan.scale == 1.0
    asked = parse_duration(budget)
    return plan.scale < 1.0 and asked is not None and plan.budget_s is not None and math.isclose(asked, plan.budget_s)


def describe_plan(plan: Plan, tp: Throughput, object_name: str) -> list[str]:
    """What a budget means, in lines to print before the run starts."""
    r, e = plan.recipe, plan.estimate
    rates = ", ".join(f"FC {k}: {1 / v:.1f} it/s" for k, v in tp.train_s_per_iteration.items())
    lines = [f"measured here: {1 / tp.render_s_per_image:.1f} renders/s; training {rates}"]
    full = f"recipe {r.name!r} as written: about {format_duration(plan.full_estimate.total_s)}"
    if plan.scale < 1.0 and plan.budget_s is not None:
        lines.append(
            f"{full}; the budget of {format_duration(plan.budget_s)} runs it at {plan.scale:.3f} of its iterations and "
            "renders:"
        )
    else:
        lines.append(f"{full}; running it as written:")
    for k, p in enumerate(r.phases):
        lines.append(
            f"  phase {k + 1}: {p.iterations} iterations on {r.phase_frames(k)} renders, FC {width_key(p.fc_sizes)}, "
            f"lr {p.lr:g}, sigma {p.sigma_px:g} px, rotation ±{p.rotation_deg:g}° (~{format_duration(e.phases_s[k])})"
        )
    tests = ", ".join(f"{t.name} {t.num_images}" for t in r.tests) or "none"
    lines.append(
        f"  renders ~{format_duration(e.render_s)}, calibration on {r.calibration.num_images} "
        f"~{format_duration(e.calibrate_s)}, test sets ({tests}) ~{format_duration(e.eval_s)}; "
        f"total about {format_duration(e.total_s)}"
    )
    known = [ref for ref in r.reference if reference_applies(ref.budget, plan)]
    if known:
        lines += [
            f"  measured with this recipe {'as written' if ref.budget == 'full' else 'at a budget of ' + ref.budget} "
            f"on {ref.object} ({ref.set}): 2D-5px {ref.proj_2d_5px:.3f}, AD{{D|I}}-10% {ref.add_adi_10pct:.3f} "
            f"({ref.source})"
            for ref in known
        ]
    else:
        lines.append(
            f"  no accuracy measured for recipe {r.name!r} at this scale yet: {object_name}'s card will say it"
        )
    return lines
