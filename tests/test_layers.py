"""The layers of robotmpc import only downward and form no cycle (an AST walk of src/).

Layers, lowest first: the base (errors, validation, random numbers, caches), models, ocp,
control, experiments, reports, cli. A module may import from its own layer or a lower one;
imports under ``TYPE_CHECKING`` and inside functions count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parents[1] / "src" / "robotmpc"
LAYERS = ("base", "models", "ocp", "control", "experiments", "reports", "cli")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SOURCE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> str:
    """The layer of a robotmpc module: its first subpackage, or base for top-level modules."""
    parts = module.split(".")
    if module == "robotmpc.__main__":
        return "cli"
    if len(parts) == 1:
        return "api"  # the package itself re-exports the public names of every layer
    return parts[1] if parts[1] in LAYERS else "base"


def imports_of(path: Path) -> set[str]:
    """Every robotmpc module that ``path`` imports (absolute or relative), at any depth."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("robotmpc"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            if target.startswith("robotmpc"):
                found.add(target)
                found.update(f"{target}.{alias.name}" for alias in node.names)
    return found


def modules() -> dict[str, Path]:
    return {module_name(path): path for path in sorted(SOURCE.rglob("*.py"))}


def resolved(target: str, known: dict[str, Path]) -> str | None:
    """The known module that an import names (``pkg.mod.name`` -> ``pkg.mod``)."""
    while target and target not in known:
        target = target.rpartition(".")[0]
    return target or None


def graph() -> dict[str, set[str]]:
    known = modules()
    edges: dict[str, set[str]] = {}
    for name, path in known.items():
        targets = {resolved(t, known) for t in imports_of(path)}
        edges[name] = {t for t in targets if t is not None and t != name}
    return edges


def test_every_module_has_a_layer() -> None:
    names = modules()
    assert len(names) > 40
    for name in names:
        assert layer_of(name) in (*LAYERS, "api"), name


def test_no_import_goes_up_a_layer() -> None:
    violations = []
    for module, targets in graph().items():
        here = layer_of(module)
        if here == "api":
            continue
        for target in targets:
            there = layer_of(target)
            if there == "api":
                violations.append(f"{module} imports the package root `robotmpc`")
            elif LAYERS.index(there) > LAYERS.index(here):
                violations.append(f"{module} ({here}) imports {target} ({there})")
    assert not violations, "\n".join(sorted(violations))


def test_no_import_cycle() -> None:
    edges = graph()
    # A package's __init__ importing its own submodules is not a cycle of the design;
    # drop edges from a package to modules inside it.
    for module, targets in edges.items():
        edges[module] = {t for t in targets if not t.startswith(module + ".")}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for target in sorted(edges.get(node, ())):
            if state.get(target) == 1:
                cycles.append([*trail[trail.index(target) :], target] if target in trail else [node, target])
            elif target not in state:
                visit(target, [*trail, target])
        state[node] = 2

    for module in sorted(edges):
        if module not in state:
            visit(module, [module])
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from robotmpc.control.plant import Plant", {"robotmpc.control.plant"}),
        ("from ..ocp import problems", {"robotmpc.ocp", "robotmpc.ocp.problems"}),
    ],
)
def test_the_walk_finds_imports(tmp_path: Path, source: str, expected: set[str], monkeypatch) -> None:
    """The checker itself: absolute and relative imports are found (else it would pass vacuously)."""
    fake = SOURCE / "models" / "_probe_for_layer_test.py"
    monkeypatch.setattr(Path, "read_text", lambda self, encoding=None: source)
    assert expected <= imports_of(fake)


def test_only_the_two_link_model_knows_its_dimensions() -> None:
    """The two-link arm's state and input counts stay in its module: no other module imports
    them, or writes the literal shapes they used to fill (a model's dimensions come from it)."""
    import re

    owner = SOURCE / "models" / "two_link.py"
    patterns = {
        "N_STATES/N_INPUTS": re.compile(r"\bN_(STATES|INPUTS)\b"),
        "a literal SX.sym size": re.compile(r"SX\.sym\(\s*\"\w+\",\s*[24]\s*\)"),
        "a literal (4,) or (2,) shape": re.compile(r"np\.(zeros|ones|empty|eye)\(\s*\(?\s*[24]\s*[,)]"),
    }
    found = [
        f"{path.relative_to(SOURCE)}:{number}: {what}"
        for path in sorted(SOURCE.rglob("*.py"))
        if path != owner
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
        for what, pattern in patterns.items()
        if pattern.search(line)
    ]
    assert not found, "\n".join(found)
