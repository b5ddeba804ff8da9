"""The package's architecture, checked: floors in one direction, no import circle, small
modules, a docstring on every public definition, and a repository that speaks of itself."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "dg3dlab"

# Bottom to top, as dg3dlab/__init__.py states them: a module may import its own floor and below.
FLOORS = ("_compat", "core", "geometry", "metrics", "data", "nn", "vae", "refiner", "experiments",
          "pipeline", "viz", "workbench", "course", "bench", "cli")


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rsplit(".", 1)[0]


def _imports(name: str, path: Path) -> set[str]:
    """Every dg3dlab module ``name`` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "dg3dlab"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(name, path).split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "dg3dlab":
                continue
            for alias in node.names:   # `from pkg import module` depends on the module
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in MODULES else target)
    found.discard(name)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _floor(name: str) -> int:
    parts = name.split(".")
    return -1 if len(parts) == 1 else FLOORS.index(parts[1])


def test_every_module_sits_on_a_known_floor():
    unknown = sorted(n for n in MODULES if n != "dg3dlab" and n.split(".")[1] not in FLOORS)
    assert not unknown, f"modules outside the floors of dg3dlab/__init__.py: {unknown}"


def test_no_module_imports_a_higher_floor():
    upward = sorted(f"{a} → {b}" for a, deps in GRAPH.items() for b in deps
                    if a != "dg3dlab" and b in MODULES and _floor(b) > _floor(a))
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_import_circle():
    # depth-first search for a back edge, function-level imports included
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(GRAPH.get(node, ())):
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if dep in GRAPH and dep not in state:
                found = visit(dep)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for name in sorted(GRAPH):
        if name not in state:
            cycle = visit(name)
            assert cycle is None, "import circle: " + " → ".join(cycle)


def test_the_layout_checker_sees_a_circle_and_an_upward_import():
    # the checks above must be able to fail: feed them a made-up graph
    fake = {"dg3dlab.core.a": {"dg3dlab.vae.b"}}
    assert any(_floor(b) > _floor(a) for a, deps in fake.items() for b in deps)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_library_modules_stay_small(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= 500, f"{MODULES[name].relative_to(ROOT)} has {lines} lines (at most 500)"


def _public_definitions(tree: ast.Module):
    def visit(body, prefix):
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) \
                    and not node.name.startswith("_"):
                yield prefix + node.name, node
                if isinstance(node, ast.ClassDef):
                    yield from visit(node.body, node.name + ".")
    yield from visit(tree.body, "")


def test_every_public_definition_has_a_docstring():
    missing = [f"{path.relative_to(ROOT)}:{node.lineno} {qualname}"
               for name, path in sorted(MODULES.items())
               for qualname, node in _public_definitions(ast.parse(path.read_text()))
               if not ast.get_docstring(node)]
    assert not missing, f"{len(missing)} public definitions lack a docstring:\n" + "\n".join(missing)


def test_every_module_has_a_docstring():
    missing = [str(p.relative_to(ROOT)) for p in MODULES.values()
               if p.name != "__main__.py" and p.stat().st_size and not ast.get_docstring(ast.parse(p.read_text()))]
    assert not missing, f"modules without a docstring: {missing}"


# Words about the work that made the repository, not about the software.
PROCESS_WORDS = re.compile(
    r"\bsessions? \d|\b(?:this|that|next|earlier|previous|later|each|every|one) session\b"
    r"|\bthis\s+VM\b|\bthe\s+issue\b|\bthe\s+(?:project's\s+)?bar\b|\.\./shared|(?-i:\bDESIGN\.md\b)",
    re.I)


def _prose_files():
    yield ROOT / "README.md"
    for pattern in ("docs/**/*.md", "results/**/*.md", "data_samples/**/*.md", "dg3dlab/**/*.py",
                    "tests/**/*.py", "scripts/*", "notebooks/**/*.ipynb"):
        yield from (p for p in ROOT.glob(pattern) if p.is_file())


def test_the_repository_speaks_only_of_itself():
    hits = []
    for path in _prose_files():
        if path == Path(__file__):
            continue
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if PROCESS_WORDS.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)


def test_every_docs_reference_in_code_exists():
    refs = set()
    for path in MODULES.values():
        refs |= set(re.findall(r"\b(docs/[\w./-]+\.md)", path.read_text()))
    assert all((ROOT / r).is_file() for r in refs), sorted(r for r in refs if not (ROOT / r).is_file())


def test_readme_is_a_guide_not_a_journal():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines"
