"""A recipe scaled to a budget: it fits, it never grows, a budget too small is refused."""

from __future__ import annotations

from dataclasses import replace

import pytest

from training.budget import BudgetError, Throughput, describe_plan, estimate, plan_budget, scale_recipe
from training.duration import DurationError, format_duration, parse_duration
from training.recipe import Reference, load_recipe

TP = Throughput(render_s_per_image=0.25, train_s_per_iteration={"256x256": 0.08, "1024x1024": 0.12})


def test_durations() -> None:
    assert parse_duration("2h") == 7200
    assert parse_duration("1h30m") == 5400
    assert parse_duration("90s") == 90
    assert parse_duration("full") is None
    for bad in ("2 hours", "", "h", "0m"):
        with pytest.raises(DurationError):
            parse_duration(bad)
    assert format_duration(3900) == "1h05m"
    assert format_duration(75) == "1m15s"


def test_a_budget_scales_iterations_and_renders_to_fit() -> None:
    recipe = load_recipe("default")
    full = estimate(recipe, TP).total_s
    plan = plan_budget(recipe, TP, 1800.0)
    assert plan.scale < 1.0
    assert plan.estimate.total_s <= 1800.0
    assert plan.estimate.total_s > 0.9 * 1800.0  # the largest scale that fits, not any
    assert plan.full_estimate.total_s == pytest.approx(full)
    for p, q in zip(plan.recipe.phases, recipe.phases, strict=True):
        assert p.iterations < q.iterations
        assert p.val_every <= p.iterations
    assert sum(r.num_images for r in plan.recipe.renders) < sum(r.num_images for r in recipe.renders)
    text = "\n".join(describe_plan(plan, TP, "mine"))
    assert f"{plan.scale:.3f} of its iterations" in text
    assert "phase 5" in text


def test_a_large_budget_runs_the_recipe_as_written_and_a_tiny_one_is_refused() -> None:
    recipe = load_recipe("box")
    plan = plan_budget(recipe, TP, 10 * 24 * 3600.0)
    assert plan.scale == 1.0
    assert plan.recipe == recipe
    assert "models/box/README.md" in "\n".join(describe_plan(plan, TP, "box"))  # the measured reference
    with pytest.raises(BudgetError, match="below the least"):
        plan_budget(recipe, TP, 60.0)


def test_scaling_keeps_the_minimums_and_the_recipe_valid() -> None:
    smallest = scale_recipe(load_recipe("duck"), 0.0)
    assert all(p.iterations == 2 for p in smallest.phases)
    assert all(r.num_images == 4 for r in smallest.renders)
    assert smallest.validation.num_images == 10
    assert [t.num_images for t in smallest.tests] == [50, 50]
    assert scale_recipe(load_recipe("default"), 0.25).render("clean2").num_images == 1000  # renders by sqrt(s)
    with pytest.raises(BudgetError):
        scale_recipe(smallest, 1.5)


def test_a_reference_measured_at_the_same_budget_is_printed_and_another_budget_is_not() -> None:
    ref = Reference(budget="30m", object="mug", set="unoccluded", proj_2d_5px=0.81, add_adi_10pct=0.42, source="card")
    recipe = replace(load_recipe("default"), reference=(ref,))
    asked = "\n".join(describe_plan(plan_budget(recipe, TP, 1800.0), TP, "mine"))
    assert "at a budget of 30m on mug (unoccluded): 2D-5px 0.810, AD{D|I}-10% 0.420 (card)" in asked
    other = "\n".join(describe_plan(plan_budget(recipe, TP, 3600.0), TP, "mine"))
    assert "mug" not in other
    assert "no accuracy measured" in other
