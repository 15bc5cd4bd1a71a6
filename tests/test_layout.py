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



def _imports_mavutil(path: Path) -> bool:
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import) and any(a.name.startswith("pymavlink.mavutil") for a in node.names):
            return True
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith("pymavlink.mavutil"):
                return True
            if node.module == "pymavlink" and any(a.name == "mavutil" for a in node.names):
                return True
    return False


_SOURCES = sorted(p for p in ROOT.glob("*/**/*.py") if ".venv" not in p.parts and "generated" not in p.parts)


@pytest.mark.parametrize("path", _SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_only_the_adapter_touches_pymavlink_globals(path):
    if path.relative_to(ROOT) == Path("onboard/mavlink/adapter.py"):
        assert _imports_mavutil(path)
        return
    assert not _imports_mavutil(path)
    if path.name != "test_layout.py":
        assert "MAVLINK20" not in path.read_text() and "MAVLINK_DIALECT" not in path.read_text()
