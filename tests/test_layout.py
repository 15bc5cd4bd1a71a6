"""The import rules that keep the layout honest, checked on the source itself."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def _top(name: str) -> str:
    return name.split(".")[0]


@pytest.mark.parametrize("path", sorted((ROOT / "onboard").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_onboard_imports_neither_sim_nor_groundstation(path):
    bad = {n for n in _imports(path) if _top(n) in {"sim", "groundstation", "swarmloc"}}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", sorted((ROOT / "onboard" / "estimation").rglob("*.py")), ids=lambda p: p.name)
def test_estimation_is_pure_numerics(path):
    allowed = {"numpy", "scipy", "__future__", "abc", "dataclasses", "typing", "math", "onboard"}
    bad = {n for n in _imports(path) if _top(n) not in allowed}
    assert not bad, f"{path.name} imports {sorted(bad)}"


def test_no_unseeded_global_random_state():
    offenders = []
    for path in ROOT.glob("*/**/*.py"):
        if ".venv" in path.parts:
            continue
        text = path.read_text()
        for needle in ("np.random.seed(", "np.random.normal(", "np.random.uniform(", "np.random.rand(", "datetime.now("):
            if needle in text and path.name != "test_layout.py":
                offenders.append(f"{path.relative_to(ROOT)}: {needle}")
    assert not offenders
