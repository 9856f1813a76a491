"""The dependency rules of the house (shared/ARCHITECTURE.md), checked on every module's imports.

Each rule names the modules it applies to and the imports they may not make (a prefix matches a package and
everything below it). Imports are read with ``ast`` from the source, those under ``TYPE_CHECKING`` included, so
a rule holds for what a module says, not only for what one run of it loads.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CORE = (
    "service.geometry",
    "service.grid",
    "service.patches",
    "service.heatmaps",
    "service.pnp",
    "service.detection",
    "service.silhouette",
    "service.parts",
    "service.ply",
    "service.zoom",
    "service.virtual_camera",
    "service.undistort",
    "service.confidence",
    "service.corner_noise",
    "service.sampling",
    "service.refinement",
)
"""The core: geometry, heatmaps, PnP, silhouettes; pure numpy/OpenCV."""

HTTP = ("fastapi", "starlette", "uvicorn", "httpx", "multipart")
SERVING = (
    "service.app",
    "service.routes",
    "service.engine",
    "service.registry",
    "service.settings",
    "service.server",
    "service.telemetry",
    "service.client",
    "service.client_core",
    "service.client_forms",
)


@dataclass(frozen=True)
class Rule:
    """Modules matching ``modules`` (but not ``exempt``) import nothing matching ``forbidden``, except what matches
    ``allowed``."""

    name: str
    modules: tuple[str, ...]
    forbidden: tuple[str, ...]
    allowed: tuple[str, ...] = ()
    exempt: tuple[str, ...] = ()


RULES = (
    Rule("the service never imports training or torch", ("service",), ("training", "torch", "bench", "tests")),
    Rule("routes never touch onnxruntime or a model's session", ("service.routes",), ("onnxruntime", "service.model")),
    Rule(
        "nothing but the server imports the app (no cycle)", ("service",), ("service.app",), exempt=("service.server",)
    ),
    Rule(
        "the core knows no HTTP, no ONNX, no pipeline, no engine",
        CORE,
        (*HTTP, "onnxruntime", "service.pipeline", "service.model", "service.batching", *SERVING),
    ),
    Rule("the pipeline knows no HTTP and no engine", ("service.pipeline",), (*HTTP, "onnxruntime", *SERVING)),
    Rule(
        "the client imports only the schemas of the service",
        ("service.client", "service.client_core", "service.client_forms"),
        ("service",),
        ("service.schemas", "service.client_core", "service.client_forms"),
    ),
)


def matches(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, module: str) -> list[tuple[str, ...]]:
    """Per import statement of ``path`` (the module ``module``) the names it may import, relative imports resolved:
    ``import a.b`` gives ``("a.b",)``, ``from a import b`` gives ``("a", "a.b")`` (``b`` may be a module)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, ...]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name,) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found += [(base, f"{base}.{a.name}") for a in node.names]
    return found


def breaks(names: tuple[str, ...], rule: Rule, module: str) -> bool:
    """Whether importing ``names`` (one imported name and what it may be) breaks ``rule`` in ``module``."""
    if any(matches(n, rule.allowed) or matches(n, (module,)) for n in names):
        return False
    return any(matches(n, rule.forbidden) for n in names)


def violations(root: Path, rules: tuple[Rule, ...] = RULES) -> list[str]:
    """``"module imports name (rule)"`` for every import that breaks a rule, over ``root/service``'s Python files."""
    out = []
    for path in sorted((root / "service").rglob("*.py")):
        module = module_name(path, root)
        for rule in rules:
            if matches(module, rule.modules) and not matches(module, rule.exempt):
                out += [
                    f"{module} imports {n[-1]} ({rule.name})" for n in imports(path, module) if breaks(n, rule, module)
                ]
    return out


def test_the_service_keeps_the_dependency_rules() -> None:
    assert violations(ROOT) == []


@pytest.mark.parametrize(
    ("module", "source", "rule"),
    [
        ("service/pnp.py", "import fastapi\n", "the core knows no HTTP"),
        ("service/refinement/score.py", "from service.engine import Engine\n", "the core knows no HTTP"),
        ("service/engine.py", "from training.eval import run\n", "never imports training"),
        ("service/model.py", "import torch\n", "never imports training or torch"),
        ("service/routes/pose.py", "import onnxruntime as ort\n", "routes never touch onnxruntime"),
        ("service/routes/pose.py", "from ..model import OnnxModel\n", "routes never touch onnxruntime"),
        ("service/pipeline/propose.py", "from service.settings import Settings\n", "the pipeline knows no HTTP"),
        ("service/routes/deps.py", "from service.app import create_app\n", "no cycle"),
        ("service/client.py", "from service.geometry import project\n", "the client imports only the schemas"),
    ],
)
def test_a_broken_rule_is_caught(tmp_path: Path, module: str, source: str, rule: str) -> None:
    path = tmp_path / module
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(source)
    found = violations(tmp_path)
    assert len(found) == 1
    assert rule in found[0]


def test_allowed_imports_pass(tmp_path: Path) -> None:
    for module, source in {
        "service/client.py": "from service.schemas import PoseResponse\nfrom service.client_core import X\n",
        "service/pipeline/propose.py": "from service.heatmaps import MEAN\nfrom .types import Region\n",
        "service/routes/pose.py": "from service.engine import Engine\n",
    }.items():
        (tmp_path / module).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / module).write_text(source)
    assert violations(tmp_path) == []
