"""The layout's rules, checked on the source: imports go one way (fc_firmware and plant import
simlink, never each other or gcs_tools, lazy imports inside functions included; simlink imports
only the standard library and pymavlink, but for the compiled wire code both sides share,
simlink.mav2, which imports numpy and numba), and no module of the four packages is over 600 lines."""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("simlink", "fc_firmware", "plant", "gcs_tools")
FORBIDDEN = {
    "fc_firmware": {"plant", "gcs_tools"},
    "plant": {"fc_firmware", "gcs_tools"},
    "simlink": {"fc_firmware", "plant", "gcs_tools"},
}
SIMLINK_MAY_IMPORT = set(sys.stdlib_module_names) | {"pymavlink", "fastcrc", "simlink"}
SIMLINK_COMPILED = {"mav2.py": {"numpy", "numba"}}  # the compiled wire code of both sides, and only it
MAX_LINES = 600


def _sources(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def _imported_roots(path: Path) -> set[tuple[str, int]]:
    """(top-level module, line) of every import in the file, at any depth (functions included)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add((node.module.split(".")[0], node.lineno))
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__" and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            out.add((node.args[0].value.split(".")[0], node.lineno))
    return out


@pytest.mark.parametrize("pkg", sorted(FORBIDDEN))
def test_imports_go_one_way(pkg):
    bad = [f"{p.relative_to(ROOT)}:{line} imports {mod}" for p in _sources(pkg)
           for mod, line in _imported_roots(p) if mod in FORBIDDEN[pkg]]
    assert not bad, "\n".join(bad)


def test_simlink_needs_only_the_standard_library_and_pymavlink():
    bad = [f"{p.relative_to(ROOT)}:{line} imports {mod}" for p in _sources("simlink")
           for mod, line in _imported_roots(p)
           if mod not in SIMLINK_MAY_IMPORT | SIMLINK_COMPILED.get(p.relative_to(ROOT / "simlink").as_posix(), set())]
    assert not bad, "\n".join(bad)
    # nothing else in simlink imports the compiled wire code: `import simlink` stays light
    users = [f"{p.relative_to(ROOT)}" for p in _sources("simlink") if p.name not in SIMLINK_COMPILED
             and re.search(r"import\s+simlink\.mav2|from\s+simlink\.mav2\s|from\s+simlink\s+import\s.*\bmav2\b|"
                           r"from\s+\.\s*import\s.*\bmav2\b|from\s+\.mav2\s", p.read_text(encoding="utf-8"))]
    assert not users, users


def test_the_import_walk_sees_lazy_imports(tmp_path):
    """The check itself can fail: an import inside a function is found."""
    f = tmp_path / "lazy.py"
    f.write_text("def f():\n    from plant.sim import Plant\n    import gcs_tools.client\n")
    assert {m for m, _ in _imported_roots(f)} == {"plant", "gcs_tools"}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_no_module_is_over_600_lines(pkg):
    long = {str(p.relative_to(ROOT)): n for p in _sources(pkg)
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, long
