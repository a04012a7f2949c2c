"""The package's layout follows the book: parts import only earlier parts, no import circles,
no function longer than MAX_FUNCTION_LINES."""
import ast
from pathlib import Path

import pierflow

PKG = Path(pierflow.__file__).resolve().parent
# the book's order; the base modules come first, the top-level assemblers last
RANK = {"config": 0, "errors": 0, "io": 0, "progress": 0, "threads": 0,
        "env": 1, "expert": 2, "policies": 3, "registry": 3.5, "eval": 4, "deploy": 5,
        "viz": 6, "book": 7, "reproduce": 7, "cli": 8, "__main__": 9, "__init__": 9,
        "kinematics": 9, "scenarios": 9, "sim": 9}          # the short paths of pierflow.env's modules
MAX_FUNCTION_LINES = 80


def _modules():
    for f in sorted(PKG.rglob("*.py")):
        yield ".".join(f.relative_to(PKG).with_suffix("").parts), f


def _imports(name: str, path: Path) -> set[str]:
    """Every pierflow module ``name`` imports (module level and inside functions)."""
    tree = ast.parse(path.read_text())
    pkg = name.split(".")[:-1] if not name.endswith("__init__") else name.split(".")[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[:len(pkg) - node.level + 1] if node.level > 1 else pkg
                mod = ".".join(base + ([node.module] if node.module else []))
            elif node.module and node.module.startswith("pierflow"):
                mod = node.module[len("pierflow."):] if node.module != "pierflow" else ""
            else:
                continue
            for alias in node.names:
                full = f"{mod}.{alias.name}" if mod else alias.name
                out.add(full if (PKG / (full.replace(".", "/") + ".py")).exists()
                        or (PKG / full.replace(".", "/")).is_dir() else mod)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("pierflow."):
                    out.add(alias.name[len("pierflow."):])
    return {m for m in out if m}


def _part(module: str) -> str:
    return module.split(".")[0]


def test_parts_import_only_earlier_parts():
    bad = []
    for name, path in _modules():
        me = _part(name)
        for dep in _imports(name, path):
            other = _part(dep)
            if "viz" in (me, other):
                continue            # figures draw any part, and commands write figures (circles: below)
            if RANK[other] > RANK[me]:
                bad.append(f"{name} imports {dep}")
    assert not bad, "imports from a later part of the book:\n" + "\n".join(bad)


def test_no_import_circle():
    graph = {name: {d for d in _imports(name, path) if not d.endswith("__init__")} for name, path in _modules()}
    graph = {k: {d for d in v if d in graph and d != k} for k, v in graph.items()}
    state: dict = {}

    def visit(n, stack):
        state[n] = 1
        for d in graph[n]:
            if state.get(d) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d, stack + [d])
        state[n] = 2

    for n in graph:
        if n not in state:
            visit(n, [n])


def test_no_function_longer_than_the_limit():
    long = []
    for name, path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name}: {n} lines")
    assert not long, "functions over the limit:\n" + "\n".join(long)


def test_the_short_paths_are_the_env_modules_and_import_pierflow_stays_light():
    import subprocess
    import sys
    code = ("import sys, pierflow; assert 'torch' not in sys.modules; "
            "from pierflow.kinematics import rollout; from pierflow import scenarios, sim; "
            "import pierflow.env.sim, pierflow.env.scenarios, pierflow.env.kinematics as k; "
            "assert sim is pierflow.env.sim and scenarios is pierflow.env.scenarios and rollout is k.rollout; "
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr
