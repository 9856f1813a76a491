"""Recipes as data: the bundled ones say what the model cards say, files round-trip, broken ones name the key."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from training.recipe import (
    RecipeError,
    bundled_recipes,
    load_recipe,
    recipe_from_dict,
    recipe_to_toml,
)

TINY = Path(__file__).parent / "fit_recipes" / "tiny.toml"
MODELS = Path(__file__).resolve().parents[2] / "models"


def test_the_bundled_recipes_are_the_model_cards_phases() -> None:
    assert {"box", "duck", "can", "default"} <= set(bundled_recipes())
    # (iterations per phase, training renders per phase) as models/NAME/README.md's "Training phases" table
    cards = {
        "box": ([12000, 16000, 22000, 24000, 16000, 16000, 12000], [1000, 1000, 1000, 5000, 5000, 5000, 7000]),
        "duck": ([12000, 16000, 22000, 24000, 16000, 16000], [1000, 1000, 1000, 5000, 9000, 13000]),
        "can": ([12000, 16000, 22000, 12000, 12000, 12000], [1000, 1000, 1000, 2000, 3000, 4000]),
    }
    for name, (iterations, frames) in cards.items():
        r = load_recipe(name)
        assert [p.iterations for p in r.phases] == iterations
        assert [r.phase_frames(k) for k in range(len(r.phases))] == frames
        assert r.phases[0].fc_sizes == (256, 256)
        assert r.phases[1].fc_sizes == (1024, 1024)
        assert [p.init for p in r.phases] == ["scratch"] + ["previous"] * (len(r.phases) - 1)
    box = load_recipe("box")
    assert [p.sigma_px for p in box.phases] == [16, 16, 16, 16, 10, 7, 7]
    assert box.render("heavy").occlusion == (0.3, 0.7)
    assert load_recipe("can").render("far_clean").distance_mm == (860.0, 1120.0)
    assert load_recipe("default").default_budget == "2h"


@pytest.mark.parametrize("name", ["box", "duck", "can", "default", str(TINY)])
def test_a_recipe_round_trips_through_its_toml(name: str, tmp_path: Path) -> None:
    recipe = load_recipe(name)
    path = tmp_path / "again.toml"
    path.write_text(recipe_to_toml(recipe))
    assert load_recipe(path) == recipe
    assert recipe_from_dict(recipe.to_dict()) == recipe


REFERENCE = {"budget": "2h", "object": "mug", "set": "unoccluded", "proj_2d_5px": 0.5, "add_adi_10pct": 0.2}
REFERENCE["source"] = "docs"


def _tiny() -> dict[str, Any]:
    return tomllib.loads(TINY.read_text())


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["phases"][0].update(lr=-1.0), "phases[0].lr: expected a positive number"),
        (lambda d: d["phases"][1].update(data=["clean", "nope"]), "phases[1].data: names renders ['nope']"),
        (lambda d: d["phases"][0].update(init="previous"), "phases[0].init: the first phase starts from"),
        (lambda d: d["phases"][1].update(fc_sizes=[16, 32]), "phases[1].fc_sizes: [16, 32] is narrower"),
        (lambda d: d["phases"][0].update(learning_rate=1.0), "phases[0]: unknown key(s) ['learning_rate']"),
        (lambda d: d["renders"][1].update(occlusion=[0.5, 1.0]), "renders[1].occlusion: expected 0 <= lo <= hi < 1"),
        (lambda d: d["renders"][1].update(first_scene=0), "renders[1]: scene 0 is also 'clean'"),
        (lambda d: d["renders"][1].update(name="clean"), "renders[1].name: name 'clean' used twice"),
        (lambda d: d.pop("validation"), "validation: missing"),
        (lambda d: d.update(preset="huge"), "preset: unknown preset 'huge'"),
        (lambda d: d.update(default_budget="two hours"), "default_budget: expected a duration"),
        (lambda d: d["validation"].update(distance_mm=900.0), "validation.distance_mm: only the calibration"),
        (lambda d: d["phases"][0].update(iterations="many"), "phases[0].iterations: expected an integer"),
        (
            lambda d: d.update(reference=[dict(REFERENCE, budget="soon")]),
            "reference[0].budget: expected a duration",
        ),
    ],
)
def test_a_broken_recipe_is_refused_naming_the_key(change: Callable[[dict[str, Any]], object], message: str) -> None:
    raw = _tiny()
    change(raw)
    with pytest.raises(RecipeError, match=r"^my\.toml: ") as info:
        recipe_from_dict(raw, "my.toml")
    assert message in str(info.value)


def test_an_unknown_recipe_name_or_bad_toml_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(RecipeError, match=r"no bundled recipe 'nope'"):
        load_recipe("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(RecipeError, match="not valid TOML"):
        load_recipe(bad)


@pytest.mark.parametrize("name", ["box", "duck", "can"])
def test_a_bundled_recipe_is_what_its_models_config_recorded_phase_by_phase(name: str) -> None:
    recipe = load_recipe(name)
    config = json.loads((MODELS / name / "config.json").read_text())
    assert len(recipe.phases) == len(config["phases"])
    for k, (p, ran) in enumerate(zip(recipe.phases, config["phases"], strict=True)):
        train, net = ran["train"], ran["network"]
        assert p.iterations == ran["iterations"]
        assert p.lr == train["lr"]
        assert min(p.warmup, p.iterations // 10) == train["warmup_iterations"]  # patchpose train's cap
        assert p.sigma_px == net["sigma_px"]
        assert list(p.fc_sizes) == net["fc_sizes"]
        assert p.rotation_deg == train["sampling"]["augment"]["rotation_deg"]
        assert p.val_every == train["val_every"]
        assert recipe.phase_frames(k) == train["train_frames"]
        assert (recipe.batch_size, recipe.seed, recipe.preset) == (train["batch_size"], train["seed"], net["preset"])
