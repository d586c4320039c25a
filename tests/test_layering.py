"""The layering of the project, read from the source with `ast` (nothing is imported):

- no import cycle among the project's modules, lazy imports (inside functions) included;
- the flight path (every module `flightstack run` can load) never imports `sim`;
- the stages of a tick (`flightstack/{sense,estimate,supervise,control,actuate,setpoints}`, `messages.py`,
  `rotation.py`) import no I/O module;
- `drivers/` imports no project module but `drivers.*` and `flightstack.messages` (the standard library and the
  bus library are theirs to use);
- `sim/` imports no private (`_name`) name of `flightstack`.

Each violation is reported as ``a -> b (file:line)``. What counts as an import: ``import a.b``, ``from a import b``
(the submodule ``a.b`` if there is one, else the module ``a``), relative imports, and ``__import__`` /
``importlib.import_module`` of a constant name, anywhere in a module. Imports under ``if TYPE_CHECKING:`` are not
executed and do not count. Importing ``a.b.c`` runs the packages ``a`` and ``a.b`` first; those implicit edges are
not counted (a package that re-exports its submodules would otherwise form a cycle with each of them).

The flight path starts at ``python -m flightstack`` / the `flightstack` script (`flightstack.__main__`,
`flightstack.tools.cli`) and the runtime, and follows every import of every module it reaches, except that in the
command modules (`flightstack.tools`) a ``cmd_*`` function is a subcommand: only ``cmd_run`` runs in `flightstack
run` (``cmd_sitl`` imports the simulator, as it must).

A violation that has to stay for a while (code being rewritten) is marked on its rule's case with
``pytest.mark.xfail(strict=True, reason="a -> b: why")``, so the mark fails, and is removed, once it is gone.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("flightstack", "drivers", "sim")

#: The stages of a tick, and the modules every stage uses.
STAGES = tuple(f"flightstack.{p}" for p in ("sense", "estimate", "supervise", "control", "actuate", "setpoints")) + (
    "flightstack.messages", "flightstack.rotation")
#: What a stage must not import: sockets, processes, threads, the bus, and the project's I/O and shell layers.
IO_MODULES = ("socket", "select", "selectors", "smbus2", "subprocess", "threading", "drivers", "flightstack.io",
              "flightstack.mavlink", "flightstack.runtime", "flightstack.tools")
#: What `drivers/` may import of the project.
DRIVER_ALLOWED = ("drivers", "flightstack.messages")
#: Where `flightstack run` starts.
FLIGHT_ROOTS = ("flightstack.__main__", "flightstack.tools.cli", "flightstack.runtime.vehicle")
COMMAND_MODULES = ("flightstack.tools",)
FLIGHT_COMMAND = "cmd_run"


@dataclass(frozen=True)
class Import:
    """`source` imports `target` at `line` of `file`; `function`: the enclosing (outermost) function, "" at module
    level; `names`: what a ``from`` import takes from a module."""

    source: str
    target: str
    file: str
    line: int
    function: str = ""
    names: tuple[str, ...] = ()

    def __str__(self) -> str:
        return f"{self.source} -> {self.target} ({self.file}:{self.line})"


def under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


# ----------------------------------------------------------------------------------------------- the source


@dataclass
class Project:
    """The modules of `PACKAGES` under `root`, and what each imports."""

    root: Path
    modules: dict[str, Path] = field(init=False)
    _imports: dict[str, tuple[Import, ...]] = field(init=False, default_factory=dict)
    _trees: dict[str, ast.Module] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.modules = {}
        for package in PACKAGES:
            for path in sorted((self.root / package).rglob("*.py")):
                parts = list(path.relative_to(self.root).with_suffix("").parts)
                if parts[-1] == "__init__":
                    parts.pop()
                self.modules[".".join(parts)] = path

    def tree(self, module: str) -> ast.Module:
        if module not in self._trees:
            self._trees[module] = ast.parse(self.modules[module].read_text(encoding="utf-8"))
        return self._trees[module]

    def file(self, module: str) -> str:
        return str(self.modules[module].relative_to(self.root))

    def imports(self, module: str) -> tuple[Import, ...]:
        """Every import of `module`, at module level and inside functions (not under ``if TYPE_CHECKING:``)."""
        if module not in self._imports:
            self._imports[module] = tuple(self._read_imports(module))
        return self._imports[module]

    def _read_imports(self, module: str) -> Iterator[Import]:
        tree, where = self.tree(module), self.file(module)
        skip = _type_checking_lines(tree)
        for node, function in _with_function(tree):
            if getattr(node, "lineno", None) in skip:
                continue
            if isinstance(node, ast.Import):
                yield from (Import(module, a.name, where, node.lineno, function) for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = self._absolute(module, node.level, node.module) if node.level else node.module or ""
                names = tuple(a.name for a in node.names)
                subs = [f"{base}.{n}" for n in names if f"{base}.{n}" in self.modules]
                yield from (Import(module, s, where, node.lineno, function) for s in subs)
                if len(subs) < len(names):
                    yield Import(module, base, where, node.lineno, function, names)
            elif isinstance(node, ast.Call) and (target := _dynamic_target(node)):
                yield Import(module, target, where, node.lineno, function)

    def _absolute(self, module: str, level: int, name: str | None) -> str:
        parts = module.split(".")
        is_package = self.modules[module].name == "__init__.py"
        parts = parts[: len(parts) - level + (1 if is_package else 0)]
        return ".".join(parts + ([name] if name else []))

    def edges(self) -> list[Import]:
        """The imports whose target is a module of the project."""
        return [i for m in self.modules for i in self.imports(m) if i.target in self.modules]


def _type_checking_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else test.attr if isinstance(test, ast.Attribute) else ""
            if name == "TYPE_CHECKING":
                for child in node.body:
                    lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _with_function(tree: ast.AST) -> Iterator[tuple[ast.AST, str]]:
    """(node, the outermost function around it or "") for every node of `tree`."""
    def walk(node: ast.AST, function: str) -> Iterator[tuple[ast.AST, str]]:
        for child in ast.iter_child_nodes(node):
            inner = child.name if not function and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) \
                else function
            yield child, inner
            yield from walk(child, inner)

    yield from walk(tree, "")


def _dynamic_target(node: ast.Call) -> str | None:
    """The module named by ``__import__("x")`` / ``importlib.import_module("x")``."""
    f = node.func
    called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
    if called in ("__import__", "import_module") and node.args and isinstance(node.args[0], ast.Constant):
        value = node.args[0].value
        return value if isinstance(value, str) else None
    return None


# ---------------------------------------------------------------------------------------------------- the rules


def strongly_connected(edges: list[Import]) -> list[set[str]]:
    """Strongly connected components of more than one module, or of a module that imports itself."""
    graph: dict[str, list[str]] = {}
    for e in edges:
        graph.setdefault(e.source, []).append(e.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[set[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm; ~150 modules, so recursion is fine
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = {stack.pop()}
            while v not in component:
                component.add(stack.pop())
            if len(component) > 1 or v in graph.get(v, ()):
                out.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def cycles(p: Project) -> list[Import]:
    """The imports that lie on an import cycle (both ends in one strongly connected component)."""
    edges = p.edges()
    components = strongly_connected(edges)
    return [e for e in edges if any(e.source in c and e.target in c for c in components)]


def flight_path(p: Project) -> dict[str, Import | None]:
    """Every module `flightstack run` can load -> the import that first reached it (None for a root)."""
    reached: dict[str, Import | None] = {r: None for r in FLIGHT_ROOTS if r in p.modules}
    todo = list(reached)
    while todo:
        module = todo.pop()
        for i in p.imports(module):
            other_command = i.function.startswith("cmd_") and i.function != FLIGHT_COMMAND
            if i.target in reached or (under(module, COMMAND_MODULES) and other_command):
                continue
            reached[i.target] = i
            if i.target in p.modules:
                todo.append(i.target)
    return reached


def sim_on_flight_path(p: Project) -> list[Import]:
    """The imports by which the flight path enters `sim` (what sim then imports is not listed again)."""
    return [i for target, i in flight_path(p).items()
            if i is not None and under(target, ("sim",)) and not under(i.source, ("sim",))]


def io_in_stages(p: Project) -> list[Import]:
    return [i for m in p.modules if under(m, STAGES) for i in p.imports(m) if under(i.target, IO_MODULES)]


def drivers_importing_the_project(p: Project) -> list[Import]:
    return [i for m in p.modules if under(m, ("drivers",)) for i in p.imports(m)
            if under(i.target, PACKAGES) and not under(i.target, DRIVER_ALLOWED)]


def private_names_in_sim(p: Project) -> list[Import]:
    """``from flightstack.x import _y``, ``import flightstack._x``, and ``m._y`` of a flightstack module alias m."""
    out = []
    for module in p.modules:
        if not under(module, ("sim",)):
            continue
        for i in p.imports(module):
            if under(i.target, ("flightstack",)):
                out += [Import(module, f"{i.target}.{n}", i.file, i.line, i.function) for n in i.names if private(n)]
                if any(private(part) for part in i.target.split(".")):
                    out.append(i)
        out += _private_attributes(p, module)
    return out


def _private_attributes(p: Project, module: str) -> list[Import]:
    tree = p.tree(module)
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if under(a.name, ("flightstack",)):
                    aliases[a.asname or "flightstack"] = a.name if a.asname else "flightstack"
        elif isinstance(node, ast.ImportFrom) and not node.level and under(node.module or "", ("flightstack",)):
            for a in node.names:
                if f"{node.module}.{a.name}" in p.modules:
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
    return [Import(module, f"{aliases[n.value.id]}.{n.attr}", p.file(module), n.lineno) for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in aliases
            and private(n.attr)]


RULES: dict[str, Callable[[Project], list[Import]]] = {
    "no import cycle": cycles,
    "no sim on the flight path": sim_on_flight_path,
    "no I/O in a stage": io_in_stages,
    "drivers import only drivers and messages": drivers_importing_the_project,
    "no private flightstack name in sim": private_names_in_sim,
}


# ---------------------------------------------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def project() -> Project:
    return Project(ROOT)


@pytest.mark.parametrize("rule", list(RULES))
def test_the_project_keeps_its_layering(project: Project, rule: str) -> None:
    """GIVEN the source WHEN read with ast THEN no import breaks `rule` (each one is listed with its line)."""
    found = sorted({str(i) for i in RULES[rule](project)})
    assert not found, f"{rule}:\n  " + "\n  ".join(found)


def test_the_reader_sees_what_the_rules_need(project: Project) -> None:
    """The analysis of this project finds lazy imports (the sitl command imports the simulator inside its
    function), reaches the runtime, the configuration and the drivers from `flightstack run`, and knows the
    stages: the rules above are not vacuous."""
    lazy = [i for i in project.edges() if i.function]
    assert any(i.source == "flightstack.tools.cli" and i.function == "cmd_sitl" and under(i.target, ("sim",))
               for i in lazy)
    path = flight_path(project)
    assert {"flightstack.runtime.vehicle", "flightstack.config.loader", "drivers.pca9685",
            "flightstack.mavlink.endpoint"} <= set(path)
    stages = [m for m in project.modules if under(m, STAGES)]
    assert {"flightstack.control.ftsmc", "flightstack.messages", "flightstack.actuate.allocation"} <= set(stages)


def _write(root: Path, files: dict[str, str]) -> Project:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return Project(root)


def test_every_rule_reports_a_planted_violation_as_a_to_b_with_the_line(tmp_path: Path) -> None:
    """GIVEN a small project with one violation of each rule WHEN checked THEN each is reported, a -> b with the
    file and line, and nothing else (the lazy, relative and dynamic forms count; TYPE_CHECKING does not)."""
    p = _write(tmp_path, {
        "flightstack/__init__.py": "",
        "flightstack/__main__.py": "from flightstack.tools.cli import main\n",
        "flightstack/messages.py": "",
        "flightstack/config/__init__.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                          "    import flightstack.runtime.vehicle\n",
        "flightstack/control/__init__.py": "",
        "flightstack/control/ftsmc.py": "import math\n\n\ndef f():\n    import socket\n",
        "flightstack/control/pid.py": "from . import ftsmc\n",
        "flightstack/runtime/__init__.py": "",
        "flightstack/runtime/vehicle.py": "import flightstack.config\n\n\ndef run():\n"
                                          "    __import__('sim.world')\n",
        "flightstack/tools/__init__.py": "",
        "flightstack/tools/cli.py": "def cmd_sitl():\n    import sim.sitl\n\n\ndef cmd_run():\n"
                                    "    from flightstack.runtime import vehicle\n",
        "drivers/__init__.py": "",
        "drivers/bus.py": "import errno\nfrom flightstack import messages\n",
        "drivers/chip.py": "from drivers import bus\n\n\ndef g():\n    from flightstack.config import x\n",
        "sim/__init__.py": "",
        "sim/sitl.py": "import sim.world\n",
        "sim/world.py": "from flightstack.control.ftsmc import _secret\nimport flightstack.control.pid as pid\n"
                        "y = pid._state\n\n\ndef h():\n    import sim.sitl\n",
    })
    found = {rule: sorted(str(i) for i in check(p)) for rule, check in RULES.items()}
    assert found == {
        "no import cycle": ["sim.sitl -> sim.world (sim/sitl.py:1)", "sim.world -> sim.sitl (sim/world.py:7)"],
        "no sim on the flight path": ["flightstack.runtime.vehicle -> sim.world (flightstack/runtime/vehicle.py:5)"],
        "no I/O in a stage": ["flightstack.control.ftsmc -> socket (flightstack/control/ftsmc.py:5)"],
        "drivers import only drivers and messages": ["drivers.chip -> flightstack.config (drivers/chip.py:5)"],
        "no private flightstack name in sim": ["sim.world -> flightstack.control.ftsmc._secret (sim/world.py:1)",
                                               "sim.world -> flightstack.control.pid._state (sim/world.py:3)"],
    }


def test_a_cycle_is_its_edges_only() -> None:
    """GIVEN a -> b -> c -> a and a tail c -> d THEN the three edges of the cycle; a self-import is a cycle."""
    edges = [Import("a", "b", "a.py", 1), Import("b", "c", "b.py", 2), Import("c", "a", "c.py", 3),
             Import("c", "d", "c.py", 4)]
    components = strongly_connected(edges)
    assert components == [{"a", "b", "c"}]
    assert strongly_connected([Import("a", "a", "a.py", 1)]) == [{"a"}]
    assert strongly_connected(edges[1:]) == []


# ---------------------------------------------------------------------------------------- the repository alone

#: A citation of a document that is not in the repository (the shared design notes and hardware references).
OUTSIDE_DOCUMENT = re.compile(r"\b(?:hardware|DESIGN|STYLE|mavlink|natnet|failsafe-authority|gcs-modes[\w-]*)\.md\b"
                              r"|\breference/|/work/" r"shared")  # split: this line must not match itself
#: The parts of the repository; each states the facts it relies on itself.
AREAS = ("flightstack", "drivers", "sim", "config", "systemd", "tests", "README.md", "pyproject.toml")
def citations(area: str) -> list[str]:
    """file:line of every citation of a document outside the repository in `area` (a folder or a file)."""
    path = ROOT / area
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file() and
                                                  p.suffix in (".py", ".md", ".yaml", ".service", ".toml"))
    return [f"{f.relative_to(ROOT)}:{n}: {line.strip()}" for f in files
            for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1) if OUTSIDE_DOCUMENT.search(line)]


@pytest.mark.parametrize("area", [
    *AREAS,
])
def test_the_code_states_the_facts_it_relies_on(area: str) -> None:
    """GIVEN an area of the repository THEN no comment or docstring sends the reader to a document outside it (a
    hardware or design note that is not shipped): the fact is written where it is used, or in the README."""
    found = citations(area)
    assert not found, "\n".join(found)
