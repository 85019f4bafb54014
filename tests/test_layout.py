"""The house rules of the tree (the issue that split cli.py): no import circles between scanbot's
modules (top-level or inside functions), no module over 500 lines, no CLI function over 60 lines."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "scanbot"


def _modules() -> dict[str, ast.Module]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        name = ".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = ast.parse(p.read_text())
    return out


def test_no_import_circles():
    mods = _modules()
    graph = {}
    for name, tree in mods.items():
        deps = set()
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("scanbot"):
                deps |= {n.module} | {f"{n.module}.{a.name}" for a in n.names}
            elif isinstance(n, ast.Import):
                deps |= {a.name for a in n.names if a.name.startswith("scanbot")}
        graph[name] = {d for d in deps if d in mods and d != name and not name.startswith(d + ".")}
    state, stack, cycles = {}, [], []

    def visit(v):  # depth-first: a grey node met again closes a circle
        state[v] = "grey"
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == "grey":
                cycles.append(stack[stack.index(w):] + [w])
            elif w not in state:
                visit(w)
        stack.pop()
        state[v] = "black"

    for v in sorted(graph):
        if v not in state:
            visit(v)
    assert not cycles, cycles


def test_no_module_over_500_lines_and_no_cli_function_over_60():
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py") if (n := len(p.read_text().splitlines())) > 500}
    assert not long, long
    for p in (PACKAGE / "cli").glob("*.py"):
        for f in ast.walk(ast.parse(p.read_text())):
            if isinstance(f, ast.FunctionDef):
                assert f.end_lineno - f.lineno + 1 <= 60, f"{p.name}: {f.name} is {f.end_lineno - f.lineno + 1} lines"
