"""The package layout stays true: every import points down the layer order of the README's
Architecture section, only sumo_bridge imports libsumo, and the criteria stay pure.

Imports are read with ``ast`` from the source, function-level and TYPE_CHECKING ones
included, so a lazy import that reaches upward fails here as well."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("networks", "sumo_bridge", "sensors", "model", "pipeline")  # bottom first
SIMULATOR_MODULES = ("libsumo", "traci")
# pure over snapshots: no session, no simulator, no files of a run
PURE_MODULES = ("pipeline/evaluation/criteria.py", "pipeline/evaluation/criteria_geometry.py",
                "pipeline/evaluation/scoring.py")
PURE_MAY_IMPORT = ("networks", "sumo_bridge.snapshot", "pipeline.evaluation")


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every import statement in a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.extend((node.lineno, f"{node.module}.{alias.name}") for alias in node.names)
    return found


def package_files(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


def upward_imports(package: str) -> list[str]:
    rank = LAYERS.index(package)
    bad = []
    for path in package_files(package):
        for line, module in imported_modules(path):
            top = module.split(".")[0]
            if top in LAYERS and LAYERS.index(top) > rank:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    return bad


@pytest.mark.parametrize("package", LAYERS)
def test_imports_point_down_the_layers(package: str) -> None:
    assert upward_imports(package) == []


def test_the_layer_check_sees_a_lazy_upward_import(tmp_path, monkeypatch) -> None:
    fake = tmp_path / "sensors"
    fake.mkdir()
    (fake / "leak.py").write_text("def f():\n    from pipeline.expert.agent import ExpertAgent\n")
    (fake / "fine.py").write_text("from networks.frames import wrap_angle\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert upward_imports("sensors") == [
        "sensors/leak.py:2 imports pipeline.expert.agent.ExpertAgent"]


def test_only_sumo_bridge_imports_the_simulator() -> None:
    bad = [f"{path.relative_to(REPO)}:{line} imports {module}"
           for package in LAYERS if package != "sumo_bridge"
           for path in package_files(package)
           for line, module in imported_modules(path)
           if module.split(".")[0] in SIMULATOR_MODULES]
    assert bad == []


def test_criteria_and_scoring_are_pure() -> None:
    bad = [f"{name}:{line} imports {module}" for name in PURE_MODULES
           for line, module in imported_modules(REPO / name)
           if module.split(".")[0] in LAYERS
           and not module.startswith(PURE_MAY_IMPORT)]
    assert bad == []


def test_pipeline_keeps_its_jobs_in_subpackages() -> None:
    top_level = sorted(p.name for p in (REPO / "pipeline").glob("*.py"))
    assert len(top_level) <= 6, top_level
