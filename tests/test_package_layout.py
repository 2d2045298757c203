"""The layering of the packages: no import cycle between the second-level parts of ``dft_data`` and
``dft_bench`` (their subpackages and top-level modules), ``dft_data`` never imports ``dft_bench`` and
nothing there imports the CLI.

The graph is read from the source with :mod:`ast`: every ``import`` statement, function-level ones
included; imports under ``if TYPE_CHECKING:`` are left out (annotations only, they never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]
TOPS = ("dft_data", "dft_bench")
CLI = ("cli", "dft_cli")  # the CLI package and the name it is installed under


def _part(module: str) -> str | None:
    """The second-level part (``dft_data.flow``, ``dft_bench.records``) a module belongs to, None outside."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] in TOPS and len(parts) >= 2 else None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, package: str) -> list[str]:
    """Modules named by the import statements of a parsed file of ``package`` (absolute names)."""
    out: list[str] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.append(base)
            out.extend(f"{base}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def import_graph(root: Path) -> dict[str, dict[str, list[str]]]:
    """``{part: {imported part or CLI: [file -> module, ...]}}`` over the packages ``TOPS`` under ``root``."""
    graph: dict[str, dict[str, list[str]]] = {}
    for top in TOPS:
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            module = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
            package = module if rel.name == "__init__" else ".".join(rel.parts[:-1])
            src = _part(module)
            if src is None:
                continue
            edges = graph.setdefault(src, {})
            for name in _imports(ast.parse(path.read_text(), str(path)), package):
                first = name.split(".")[0]
                dst = _part(name) if first in TOPS else first if first in CLI else None
                if dst is not None and dst != src:
                    edges.setdefault(dst, []).append(f"{rel}.py -> {name}")
    return graph


def cycles(graph: dict[str, dict[str, list[str]]]) -> list[list[str]]:
    """The strongly connected components of more than one part (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return sorted(found)


def _explain(graph: dict[str, dict[str, list[str]]], comp: list[str]) -> str:
    lines = [" <-> ".join(comp)]
    for a in comp:
        for b in comp:
            lines += [f"    {e}" for e in graph.get(a, {}).get(b, [])[:3]]
    return "\n".join(lines)


def test_no_cycle_between_subpackages() -> None:
    graph = import_graph(PROJECT)
    assert {"dft_data.flow", "dft_data.geometry", "dft_bench.trackers", "dft_bench.model"} <= set(graph)
    found = cycles(graph)
    assert not found, "import cycles between packages:\n" + "\n".join(_explain(graph, c) for c in found)


def test_data_never_imports_bench_and_nothing_imports_the_cli() -> None:
    graph = import_graph(PROJECT)
    wrong = [e for part, edges in graph.items() for dst, es in edges.items() for e in es
             if (part.startswith("dft_data.") and dst.startswith("dft_bench.")) or dst in CLI]
    assert not wrong, "\n".join(wrong)


def test_the_checker_finds_a_cycle_through_a_function_level_import(tmp_path: Path) -> None:
    pkg = tmp_path / "dft_data"
    for name, text in {
        "__init__.py": "",
        "a/__init__.py": "",
        "a/x.py": "def f():\n    from dft_data.b.y import g\n    return g\n",
        "b/__init__.py": "",
        "b/y.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from dft_data.c import z\n"
                  "from ..c import w\n",
        "c/__init__.py": "from dft_data.a import x\n",
    }.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    (tmp_path / "dft_bench").mkdir()
    graph = import_graph(tmp_path)
    assert set(graph["dft_data.b"]) == {"dft_data.c"}  # the relative import counts, TYPE_CHECKING does not
    assert cycles(graph) == [["dft_data.a", "dft_data.b", "dft_data.c"]]
    (pkg / "c" / "__init__.py").write_text("")
    assert cycles(import_graph(tmp_path)) == []


def test_the_lazy_kitti_names_match_the_type_checking_imports() -> None:
    import dft_data.kitti as kitti

    tree = ast.parse((PROJECT / "dft_data" / "kitti" / "__init__.py").read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If) and _is_type_checking(n.test))
    checked = {
        (node.module.rsplit(".", 1)[1], a.name)
        for node in block.body
        if isinstance(node, ast.ImportFrom) and node.module
        for a in node.names
    }
    lazy = {(module, name) for module, names in kitti._SOURCE.items() for name in names}
    assert checked == lazy
    assert all(getattr(kitti, name) is not None for name in kitti.__all__)
