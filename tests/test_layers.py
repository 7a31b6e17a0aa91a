"""The layers' one-way imports (README, "Layout"): scenarios <- planners <- companion; sim_bridge on
scenarios and the MAVLink layer; the MAVLink layer (companion/mavlink) on nothing else of ours.

Every import statement of every module counts, at module level or inside a function, and so do
`import_module("...")` and `__import__("...")` with a literal name; a relative import is refused
outright (the project writes absolute ones, which this test can read). Only the `sm2p` entry point
(companion/cli.py), which composes the layers' commands, may name other layers' command modules in
strings; its own import statements follow the companion's rule."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("scenarios", "planners", "companion", "sim_bridge")
MAVLINK = "companion.mavlink"
COMPOSER = "companion.cli"

# layer -> the layers it may import (itself included)
ALLOWED = {
    "scenarios": {"scenarios"},
    MAVLINK: {MAVLINK},
    "planners": {"scenarios", "planners"},
    "sim_bridge": {"scenarios", MAVLINK, "sim_bridge"},
    "companion": {"scenarios", "planners", MAVLINK, "companion"},
}


def layer_of(module: str) -> str | None:
    if module == MAVLINK or module.startswith(MAVLINK + "."):
        return MAVLINK
    top = module.split(".")[0]
    return top if top in OURS else None


def _dynamic_import(node: ast.AST) -> str | None:
    """The literal module name of `import_module("x")`, `importlib.import_module("x")`, `__import__("x")`."""
    if not (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)):
        return None
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    return node.args[0].value if name in ("import_module", "__import__") else None


def imported_names(tree: ast.AST, strings: bool = True) -> list[tuple[int, str]]:
    """(line, dotted name) of every import in `tree` (with `strings`, the dynamic ones too); a
    relative import is returned as "." so that every layer refuses it."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            out.append((node.lineno, "."))
        elif isinstance(node, ast.ImportFrom) and node.module:
            # `from a.b import c` as a.b.c: c may be a module (`from companion import copilot`)
            out += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
        elif strings and _dynamic_import(node) is not None:
            out.append((node.lineno, _dynamic_import(node)))
    return out


def violations(module: str, source: str) -> list[str]:
    mine = layer_of(module)
    if mine is None:
        return []
    bad = []
    for line, name in imported_names(ast.parse(source), strings=module != COMPOSER):
        if name == ".":
            bad.append(f"{module}:{line}: a relative import (write it absolute)")
            continue
        theirs = layer_of(name)
        if name == "companion":   # the bare package (empty): importing it imports no layer
            continue
        if theirs is not None and theirs not in ALLOWED[mine]:
            bad.append(f"{module}:{line} imports {name} ({mine} may import {sorted(ALLOWED[mine])})")
    return bad


def modules():
    for top in OURS:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            yield ".".join(parts), path


def test_every_import_follows_the_layers():
    found = [v for module, path in modules() for v in violations(module, path.read_text(encoding="utf-8"))]
    assert found == []


def test_the_composer_is_the_only_module_that_names_every_layer():
    source = (ROOT / "companion" / "cli.py").read_text(encoding="utf-8")
    assert {"sim_bridge.commands", "planners.commands", "scenarios.commands"} <= set(
        ast.literal_eval(next(n.value for n in ast.walk(ast.parse(source))
                              if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "COMMAND_MODULES")))


@pytest.mark.parametrize("module, source, expected", [
    ("scenarios.world", "from planners.roadmap import Roadmap\n", 1),
    ("scenarios.world", "def f():\n    import planners.heli.guide\n", 1),
    ("companion.mavlink.links", "from scenarios.errors import UserError\n", 1),
    ("companion.mavlink.links", "from companion import mavlink\nimport companion.mavlink.errors\n", 0),
    ("companion.mavlink.links", "from companion.copilot import Copilot\n", 1),
    ("sim_bridge.aircraft", "from companion.mavlink.plan_items import FenceShape\n", 0),
    ("sim_bridge.aircraft", "from companion.copilot import Copilot\n", 1),
    ("sim_bridge.aircraft", "from companion import copilot\n", 1),
    ("planners.heli.agent", "import importlib\nimportlib.import_module('companion.copilot')\n", 1),
    ("companion.copilot", "import sim_bridge.sitl\n", 1),
    ("companion.copilot", "from planners.heli import agent\nimport numpy\n", 0),
    ("companion.mavlink.links", "from ..session import CompanionSession\n", 1),
    ("scenarios.world", "from importlib import import_module\nimport_module('planners.ssp')\n", 1),
    ("scenarios.world", "__import__('companion.mavlink')\n", 1),
    ("companion.cli", "import sim_bridge.commands\n", 1),
    ("companion.cli", "import importlib\nimportlib.import_module('sim_bridge.commands')\n", 0),
])
def test_the_checker_catches_a_broken_rule(module, source, expected):
    assert len(violations(module, source)) == expected



def long_functions(source: str, limit: int = 80) -> list[tuple[str, int]]:
    """(name, lines) of every function longer than `limit` lines, its decorators and docstring included."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            first = min([node.lineno] + [d.lineno for d in node.decorator_list])
            if node.end_lineno - first + 1 > limit:
                out.append((node.name, node.end_lineno - first + 1))
    return out


def test_no_function_is_longer_than_80_lines():
    """The README's "no function is over 80 lines" (Layout)."""
    found = [(module, *f) for module, path in modules() for f in long_functions(path.read_text(encoding="utf-8"))]
    assert found == []


def test_the_length_rule_counts_decorators_docstrings_and_nested_functions():
    body = "\n".join(f"    x{i} = {i}" for i in range(77))
    source = f"@njit\ndef f():\n    \"\"\"doc\"\"\"\n{body}\n\n\ndef g():\n    def h():\n{body.replace('    ', '        ')}\n"
    # f: decorator + def + docstring + 77 = 80 lines (allowed); h: def + 77 = 78; g: 79.
    assert long_functions(source) == []
    assert long_functions(source, limit=79) == [("f", 80)]
    assert long_functions(source + "        y = 1\n        z = 2\n", limit=79) == [("f", 80), ("g", 81), ("h", 80)]
