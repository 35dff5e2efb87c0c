"""The house rules that keep the tree readable: an acyclic package, a short top level, no lab notebook in the code."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from tests.conftest import ROOT

PACKAGE = ROOT / "viptl"
TOP_LEVEL_MODULE_LIMIT = 4  # besides __init__.py: everything else lives in a package named for its kind
HISTORY = re.compile(
    r"20[0-9]{2}-[0-9]{2}-[0-9]{2}|(fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|thirteenth|fourteenth) "
    r"|at trial [0-9]+|against 0\.[0-9]{3}"
)


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The viptl modules ``path`` imports anywhere in its body (function-level imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if (
            isinstance(node, ast.ImportFrom)
            and node.module
            and node.module.split(".")[0] == "viptl"
            and node.level == 0
        ):
            names = [f"{node.module}.{a.name}" for a in node.names]
            found |= {n for n in names if n in modules} or {node.module}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "viptl"}
    return {m for m in found if m in modules}


def import_graph() -> dict[str, set[str]]:
    """Module -> the viptl modules it imports; importing a module also runs its packages' ``__init__``.

    A package's ``__init__`` that the importer itself lives in is left out: Python has it
    half-imported already, which is not a cycle.
    """
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    modules = set(paths)
    graph = {}
    for name, path in paths.items():
        own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
        edges = set()
        for target in _imports(path, modules):
            parts = target.split(".")
            edges |= {".".join(parts[:i]) for i in range(2, len(parts) + 1)} - own - {name}
        graph[name] = {e for e in edges if e in modules}
    return graph


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        stack.pop()
        return None

    for module in sorted(graph):
        if module not in state and (cycle := visit(module)):
            raise AssertionError("import cycle: " + " -> ".join(cycle))


def test_the_cycle_check_finds_a_cycle(tmp_path, monkeypatch):
    """The check itself: two modules importing each other inside functions are a cycle."""
    package = tmp_path / "viptl"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("def f():\n    from viptl.b import g\n")
    (package / "b.py").write_text("def g():\n    import viptl.a\n")
    monkeypatch.setattr(__import__(__name__, fromlist=["x"]), "ROOT", tmp_path)
    monkeypatch.setattr(__import__(__name__, fromlist=["x"]), "PACKAGE", package)
    assert import_graph() == {"viptl": set(), "viptl.a": {"viptl.b"}, "viptl.b": {"viptl.a"}}
    try:
        test_the_package_has_no_import_cycle()
    except AssertionError as err:
        assert "viptl.a -> viptl.b -> viptl.a" in str(err)
    else:
        raise AssertionError("the cycle was not found")


def test_the_top_level_holds_only_packages_and_a_few_modules():
    modules = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert len(modules) <= TOP_LEVEL_MODULE_LIMIT, modules


def test_code_configs_and_test_names_carry_no_dated_history():
    """Dates, session numbers and before/after scores belong to benchmarks/results/, not to code or test names."""
    assert all(
        HISTORY.search(s) for s in ("on 2026-12-20", "the sixth session", "0.85 at trial 50", "0.90 against 0.852")
    )
    offending = []
    for folder in ("viptl", "conf", "tests"):
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix not in (".py", ".yaml") or path == Path(__file__):
                continue
            for number, line in enumerate(path.read_text().splitlines(), start=1):
                if HISTORY.search(line) and (folder != "tests" or line.lstrip().startswith("def test_")):
                    offending.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offending, "\n".join(offending)
