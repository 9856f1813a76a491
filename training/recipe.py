"""A training recipe as data: the renders, the phases and the held-out sets of one model, read from TOML.

A recipe (``training/recipes/NAME.toml``, or any file) says everything ``patchpose fit`` does for an
object, in this layout (every key is checked; an unknown key is an error):

* top level: ``name``, ``description``, ``default_budget`` (``"full"`` or a duration, :mod:`training.duration`),
  ``preset`` (:data:`training.network.PRESETS`), ``batch_size`` (patches per step), ``seed``;
* ``[[renders]]``: the training renders (train appearance pool), each ``name``, ``num_images``,
  ``occlusion = [lo, hi]`` (occluded fraction of the object, ``0 <= lo <= hi < 1``), ``seed`` (``patchpose
  synth --seed``), ``first_scene`` (its first BOP scene id; the sets' scenes must not overlap, and a phase's
  renders are read in scene order) and optionally ``distance_mm = [near, far]`` (``|t_m2c|``, mm; default
  600-1000);
* ``[validation]``, ``[calibration]``: held-out renders of the train pool, unoccluded (``num_images``,
  ``seed``; the calibration also ``distance_mm``, the apparent distance of the rescaled pass, default the far
  end of the training range);
* ``[[tests]]``: held-out renders of the test pool the model card reports (``name``, ``num_images``,
  ``occlusion``, ``seed``, optionally ``depth = true`` for BOP 2019's VSD);
* ``[[phases]]``, in order: ``iterations``, ``data`` (names of ``renders``: the phase trains on their union),
  ``init`` (``"scratch"``, or ``"previous"``: the previous phase's final weights, a fresh schedule), ``lr``,
  ``warmup`` (iterations), ``sigma_px`` (target σ, px), ``fc_sizes = [fc1, fc2]`` (network width; a phase
  started from the previous one may only widen it), ``rotation_deg`` (in-plane patch rotation augmentation,
  ±degrees), ``val_every`` (iterations) and optionally ``note``;
* ``[[reference]]``: measured results of this recipe (``budget``, ``object``, ``set``, ``proj_2d_5px``,
  ``add_adi_10pct``, ``source``), printed before a run at that budget.

:func:`load_recipe` reads and validates a file into a :class:`Recipe` (a :class:`RecipeError` names the
file, the key and the problem); :func:`recipe_to_toml` writes one back (``load(dump(r)) == r``).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

from training.duration import DurationError, parse_duration
from training.network import PRESETS

RECIPES_DIR = Path(__file__).resolve().parent / "recipes"
DEFAULT_RECIPE = "default"
DEFAULT_DISTANCE_MM = (600.0, 1000.0)
IMAGES_PER_SCENE = 1000
"""``patchpose synth``'s default: render ``i`` of a set goes to scene ``first_scene + i // 1000``."""


class RecipeError(ValueError):
    """A recipe file that cannot be read or that breaks a rule (the message names the file and the key)."""


@dataclass(frozen=True)
class RenderSet:
    """One ``patchpose synth`` call into the training pool: ``num_images`` renders occluded ``occlusion``."""

    name: str
    num_images: int
    occlusion: tuple[float, float]
    seed: int
    first_scene: int
    distance_mm: tuple[float, float] = DEFAULT_DISTANCE_MM

    def scenes(self) -> range:
        """The BOP scene ids its renders fill (:data:`IMAGES_PER_SCENE` images each)."""
        return range(self.first_scene, self.first_scene + math.ceil(self.num_images / IMAGES_PER_SCENE))


@dataclass(frozen=True)
class HeldOut:
    """Unoccluded held-out renders of the train pool (validation, calibration).

    ``distance_mm``: for the calibration, the apparent distance (mm) of the rescaled pass; ``None`` is the far
    end of the training range (``patchpose calibrate``'s default). Unused by the validation.
    """

    num_images: int
    seed: int
    distance_mm: float | None = None


@dataclass(frozen=True)
class TestSet:
    """Held-out renders of the test pool that the model card reports."""

    __test__ = False  # not a pytest class

    name: str
    num_images: int
    occlusion: tuple[float, float]
    seed: int
    depth: bool = False


@dataclass(frozen=True)
class Phase:
    """One ``patchpose train`` run of the recipe (module docstring)."""

    iterations: int
    data: tuple[str, ...]
    init: Literal["scratch", "previous"]
    lr: float
    warmup: int
    sigma_px: float
    fc_sizes: tuple[int, int]
    rotation_deg: float
    val_every: int
    note: str = ""


@dataclass(frozen=True)
class Reference:
    """A measured result of the recipe at a budget (``"full"`` or a duration) on one object's test set."""

    budget: str
    object: str
    set: str
    proj_2d_5px: float
    add_adi_10pct: float
    source: str


@dataclass(frozen=True)
class Recipe:
    """A whole recipe (module docstring)."""

    name: str
    description: str
    renders: tuple[RenderSet, ...]
    phases: tuple[Phase, ...]
    validation: HeldOut
    calibration: HeldOut
    tests: tuple[TestSet, ...]
    default_budget: str = "full"
    preset: str = "cpu"
    batch_size: int = 64
    seed: int = 0
    reference: tuple[Reference, ...] = field(default=())

    def render(self, name: str) -> RenderSet:
        """The render set called ``name``."""
        for r in self.renders:
            if r.name == name:
                return r
        raise KeyError(name)

    def phase_frames(self, k: int) -> int:
        """Training renders phase ``k`` (0-based) trains on."""
        return sum(self.render(n).num_images for n in self.phases[k].data)

    def total_iterations(self) -> int:
        return sum(p.iterations for p in self.phases)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples as lists), the inverse of :func:`recipe_from_dict`."""
        return json.loads(json.dumps(_plain(self)))


# ------------------------------------------------------------------------------------------ reading


def _plain(obj: Any) -> Any:
    if hasattr(obj, "__dataclass_fields__"):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


class _Reader:
    """Typed access to one table of the file, every error naming ``where``."""

    def __init__(self, source: str, where: str, table: Any) -> None:
        self.source, self.where = source, where
        if not isinstance(table, Mapping):
            self.fail(f"expected a table, got {table!r}")
        self.table: Mapping[str, Any] = table
        self.used: set[str] = set()

    def fail(self, message: str, key: str | None = None) -> None:
        at = self.where if key is None else (f"{self.where}.{key}" if self.where else key)
        raise RecipeError(f"{self.source}: {at}: {message}")

    def raw(self, key: str, default: Any = ..., kind: str = "a value") -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                self.fail(f"missing (expected {kind})", key)
            return default
        return self.table[key]

    def string(self, key: str, default: Any = ...) -> str:
        v = self.raw(key, default, "a string")
        if not isinstance(v, str):
            self.fail(f"expected a string, got {v!r}", key)
        return v

    def integer(self, key: str, default: Any = ..., minimum: int = 0) -> int:
        v = self.raw(key, default, "an integer")
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f"expected an integer, got {v!r}", key)
        if v < minimum:
            self.fail(f"expected an integer >= {minimum}, got {v}", key)
        return int(v)

    def number(self, key: str, default: Any = ..., positive: bool = False) -> float:
        v = self.raw(key, default, "a number")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(f"expected a number, got {v!r}", key)
        if positive and v <= 0:
            self.fail(f"expected a positive number, got {v}", key)
        return float(v)

    def boolean(self, key: str, default: Any = ...) -> bool:
        v = self.raw(key, default, "true or false")
        if not isinstance(v, bool):
            self.fail(f"expected true or false, got {v!r}", key)
        return v

    def pair(self, key: str, default: Any = ...) -> tuple[float, float]:
        v = self.raw(key, default, "[lo, hi]")
        ok = isinstance(v, (list, tuple)) and len(v) == 2
        if not ok or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            self.fail(f"expected [lo, hi] (two numbers), got {v!r}", key)
        lo, hi = float(v[0]), float(v[1])
        if lo > hi:
            self.fail(f"expected lo <= hi, got {v!r}", key)
        return lo, hi

    def tables(self, key: str, required: bool = True) -> list[_Reader]:
        v = self.raw(key, ... if required else [], "an array of tables")
        if not isinstance(v, list):
            self.fail(f"expected an array of tables ([[{key}]]), got {v!r}", key)
        return [_Reader(self.source, f"{key}[{i}]", t) for i, t in enumerate(v)]

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            self.fail(f"unknown key(s) {unknown}; known: {sorted(self.used)}")


def _occlusion(r: _Reader) -> tuple[float, float]:
    occ = r.pair("occlusion")
    if not 0.0 <= occ[0] <= occ[1] < 1.0:
        r.fail(f"expected 0 <= lo <= hi < 1, got {list(occ)}", "occlusion")
    return occ


def _render(r: _Reader) -> RenderSet:
    out = RenderSet(
        name=r.string("name"),
        num_images=r.integer("num_images", minimum=1),
        occlusion=_occlusion(r),
        seed=r.integer("seed"),
        first_scene=r.integer("first_scene"),
        distance_mm=r.pair("distance_mm", DEFAULT_DISTANCE_MM),
    )
    if out.distance_mm[0] <= 0:
        r.fail(f"expected positive distances, got {list(out.distance_mm)}", "distance_mm")
    r.done()
    return out


def _held_out(r: _Reader, with_distance: bool) -> HeldOut:
    distance = None
    if r.table.get("distance_mm") is not None:
        if not with_distance:
            r.fail("only the calibration has an apparent distance", "distance_mm")
        distance = r.number("distance_mm", positive=True)
    r.used.add("distance_mm")
    out = HeldOut(num_images=r.integer("num_images", minimum=1), seed=r.integer("seed"), distance_mm=distance)
    r.done()
    return out


def _test(r: _Reader) -> TestSet:
    out = TestSet(
        name=r.string("name"),
        num_images=r.integer("num_images", minimum=1),
        occlusion=_occlusion(r),
        seed=r.integer("seed"),
        depth=r.boolean("depth", False),
    )
    r.done()
    return out


def _phase(r: _Reader) -> Phase:
    data = r.raw("data", kind="a list of render names")
    if not isinstance(data, list) or not data or not all(isinstance(d, str) for d in data):
        r.fail(f"expected a non-empty list of render names, got {data!r}", "data")
    init = r.string("init")
    if init not in ("scratch", "previous"):
        r.fail(f'expected "scratch" or "previous", got {init!r}', "init")
    fc = r.raw("fc_sizes", kind="[fc1, fc2]")
    if not (
        isinstance(fc, list)
        and len(fc) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in fc)
    ):
        r.fail(f"expected [fc1, fc2] (two positive integers), got {fc!r}", "fc_sizes")
    out = Phase(
        iterations=r.integer("iterations", minimum=1),
        data=tuple(data),
        init="scratch" if init == "scratch" else "previous",
        lr=r.number("lr", positive=True),
        warmup=r.integer("warmup"),
        sigma_px=r.number("sigma_px", positive=True),
        fc_sizes=(int(fc[0]), int(fc[1])),
        rotation_deg=r.number("rotation_deg"),
        val_every=r.integer("val_every", minimum=1),
        note=r.string("note", ""),
    )
    if not 0.0 <= out.rotation_deg <= 180.0:
        r.fail(f"expected 0-180 degrees, got {out.rotation_deg}", "rotation_deg")
    r.done()
    return out


def _reference(r: _Reader) -> Reference:
    out = Reference(
        budget=r.string("budget"),
        object=r.string("object"),
        set=r.string("set"),
        proj_2d_5px=r.number("proj_2d_5px"),
        add_adi_10pct=r.number("add_adi_10pct"),
        source=r.string("source"),
    )
    try:
        parse_duration(out.budget)
    except DurationError as exc:
        r.fail(str(exc), "budget")
    r.done()
    return out


def _unique(r: _Reader, key: str, names: Sequence[str]) -> None:
    seen: set[str] = set()
    for i, n in enumerate(names):
        if n in seen:
            r.fail(f"name {n!r} used twice", f"{key}[{i}].name")
        seen.add(n)


def recipe_from_dict(raw: Mapping[str, Any], source: str = "<recipe>") -> Recipe:
    """Validate the parsed TOML (or :meth:`Recipe.to_dict`) ``raw``; :class:`RecipeError` names ``source``."""
    top = _Reader(source, "", raw)
    renders = tuple(_render(t) for t in top.tables("renders"))
    phases = tuple(_phase(t) for t in top.tables("phases"))
    tests = tuple(_test(t) for t in top.tables("tests"))
    recipe = Recipe(
        name=top.string("name"),
        description=top.string("description", ""),
        renders=renders,
        phases=phases,
        validation=_held_out(_Reader(source, "validation", top.raw("validation", kind="a table")), False),
        calibration=_held_out(_Reader(source, "calibration", top.raw("calibration", kind="a table")), True),
        tests=tests,
        default_budget=top.string("default_budget", "full"),
        preset=top.string("preset", "cpu"),
        batch_size=top.integer("batch_size", 64, minimum=1),
        seed=top.integer("seed", 0),
        reference=tuple(_reference(t) for t in top.tables("reference", required=False)),
    )
    top.done()
    if recipe.preset not in PRESETS:
        top.fail(f"unknown preset {recipe.preset!r}; known: {sorted(PRESETS)}", "preset")
    try:
        parse_duration(recipe.default_budget)
    except DurationError as exc:
        top.fail(str(exc), "default_budget")
    if not renders:
        top.fail("at least one [[renders]] set", "renders")
    if not phases:
        top.fail("at least one [[phases]] entry", "phases")
    _unique(top, "renders", [r.name for r in renders])
    _unique(top, "tests", [t.name for t in tests])
    owner: dict[int, str] = {}
    for i, rs in enumerate(renders):
        for scene in rs.scenes():
            if scene in owner:
                top.fail(f"scene {scene} is also {owner[scene]!r}'s: choose another first_scene", f"renders[{i}]")
            owner[scene] = rs.name
    known = {r.name for r in renders}
    for k, p in enumerate(phases):
        at = f"phases[{k}]"
        missing = [n for n in p.data if n not in known]
        if missing:
            top.fail(f"names renders {missing} that the recipe does not define (it has {sorted(known)})", f"{at}.data")
        if k == 0 and p.init != "scratch":
            top.fail('the first phase starts from "scratch"', f"{at}.init")
        if p.init == "previous" and any(a < b for a, b in zip(p.fc_sizes, phases[k - 1].fc_sizes, strict=True)):
            top.fail(
                f"{list(p.fc_sizes)} is narrower than the previous phase's {list(phases[k - 1].fc_sizes)}: "
                "a phase started from the previous one may only widen the network",
                f"{at}.fc_sizes",
            )
    return recipe


def recipe_path(name_or_path: str | Path) -> Path:
    """A bundled recipe's file (``training/recipes/NAME.toml``) for a bare name, else the path given."""
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        path = RECIPES_DIR / f"{text}.toml"
        if not path.is_file():
            raise RecipeError(f"no bundled recipe {text!r} (known: {bundled_recipes()}); give a .toml file")
        return path
    path = Path(text)
    if not path.is_file():
        raise RecipeError(f"no recipe file {path}")
    return path


def bundled_recipes() -> list[str]:
    """Names of the recipes in ``training/recipes/``."""
    return sorted(p.stem for p in RECIPES_DIR.glob("*.toml"))


def load_recipe(name_or_path: str | Path) -> Recipe:
    """Read and validate a recipe (a bundled name or a TOML file); :class:`RecipeError`."""
    path = recipe_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"{path}: not valid TOML: {exc}") from exc
    return recipe_from_dict(raw, str(path))


# ------------------------------------------------------------------------------------------ writing


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = repr(v)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def _toml_table(d: Mapping[str, Any]) -> list[str]:
    return [f"{k} = {_toml_value(v)}" for k, v in d.items() if v is not None]


def recipe_to_toml(recipe: Recipe) -> str:
    """The recipe as a TOML file that :func:`load_recipe` reads back to an equal :class:`Recipe`."""
    d = recipe.to_dict()
    arrays = ("renders", "phases", "tests", "reference")
    tables = ("validation", "calibration")
    lines = _toml_table({k: v for k, v in d.items() if k not in arrays + tables})
    for key in tables:
        lines += ["", f"[{key}]", *_toml_table(d[key])]
    for key in arrays:
        for entry in d[key]:
            lines += ["", f"[[{key}]]", *_toml_table(entry)]
    return "\n".join(lines) + "\n"


def scaled(recipe: Recipe, **changes: Any) -> Recipe:
    """``dataclasses.replace`` re-validated: a changed recipe that breaks a rule raises :class:`RecipeError`."""
    return recipe_from_dict(replace(recipe, **changes).to_dict(), f"{recipe.name} (scaled)")
