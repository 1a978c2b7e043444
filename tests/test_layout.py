"""The package's layers import downwards only: no module reaches itself through its imports."""

import ast
from pathlib import Path

import networkx

SOURCE = Path(__file__).parents[1] / "src"


def _module_names() -> dict[str, Path]:
    names = {}
    for path in (SOURCE / "stochact").rglob("*.py"):
        parts = path.relative_to(SOURCE).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The stochact modules `path` imports anywhere in it: at module level, in functions and under TYPE_CHECKING."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("stochact"):
            for alias in node.names:
                name = f"{node.module}.{alias.name}"
                found.add(name if name in modules else node.module)
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("stochact")}
    return {name for name in found if name in modules}


def test_no_module_imports_itself_through_others():
    modules = _module_names()
    graph = networkx.DiGraph()
    for name, path in modules.items():
        graph.add_edges_from((name, target) for target in _imports(path, modules) if target != name)
    circles = [sorted(circle) for circle in networkx.simple_cycles(graph)]
    assert not circles, f"import circles: {circles[:3]}"
