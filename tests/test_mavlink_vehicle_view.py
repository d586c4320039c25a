"""The MAVLink endpoint reaches the vehicle through one adapter (flightstack/mavlink/vehicle_view.py), so that the
runtime's public API can replace what it reads in one place.

Read from the source with `ast` (nothing is run): the adapter's docstring lists exactly the stack attributes it
reads, no other module of the package touches the stack, and nothing in the package probes objects with hasattr.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from flightstack.mavlink.common import Access, Route
from flightstack.mavlink.endpoint import _merged

PKG = Path(__file__).resolve().parents[1] / "flightstack" / "mavlink"
VIEW = PKG / "vehicle_view.py"


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def _stack_reads(tree: ast.Module) -> set[str]:
    """Names X of every `self._stack.X` in the module."""
    return {node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)
            and node.value.attr == "_stack" and isinstance(node.value.value, ast.Name) and node.value.value.id == "self"}


def _documented(tree: ast.Module) -> set[str]:
    """The attributes the VehicleView docstring's "Vehicle names used" paragraph names (`name...`)."""
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "VehicleView")
    doc = ast.get_docstring(cls) or ""
    part = doc.split("Vehicle names used", 1)[1]
    return {m.group(1) for m in re.finditer(r"`([A-Za-z_][A-Za-z0-9_]*)", part)}


def test_the_adapter_documents_exactly_the_stack_attributes_it_reads():
    """GIVEN vehicle_view.py THEN the set of `self._stack.X` it reads equals the set its docstring lists: an
    attribute read but not listed (or listed but no longer read) fails here."""
    tree = _tree(VIEW)
    reads, listed = _stack_reads(tree), _documented(tree)
    assert reads, "the adapter reads nothing? (the test's parser no longer matches the file)"
    assert reads - listed == set(), f"read but not listed in VehicleView's docstring: {sorted(reads - listed)}"
    assert listed - reads == set(), f"listed in VehicleView's docstring but not read: {sorted(listed - reads)}"


def _vehicle_public_names() -> set[str]:
    """The runtime Vehicle's public names: its class's (methods, properties) and what its __init__ sets."""
    tree = _tree(PKG.parent / "runtime" / "vehicle.py")
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Vehicle")
    names = {n.name for n in cls.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    names |= {t.id for n in cls.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    init = next(n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == "__init__")
    names |= {t.attr for n in ast.walk(init) if isinstance(n, ast.Assign) for t in n.targets
              if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self"}
    return {n for n in names if not n.startswith("_")}


def test_the_adapter_reads_only_the_vehicles_public_names():
    """GIVEN vehicle_view.py and flightstack/runtime/vehicle.py THEN every `self._stack.X` the adapter reads is a
    public name of the Vehicle (a method, a property, or a stage/part its constructor sets): no private name, and
    none of the old FlightStack's that the Vehicle no longer has."""
    reads, public = _stack_reads(_tree(VIEW)), _vehicle_public_names()
    assert "snapshot" in public and "arm" in public  # the parser still matches the file
    assert reads - public == set(), f"not a public name of the Vehicle: {sorted(reads - public)}"


def _hands_on(call: ast.Call) -> bool:
    """A call that may receive the stack: VehicleView(stack), and the endpoint's own constructors."""
    f = call.func
    return (isinstance(f, ast.Name) and f.id in ("VehicleView", "cls")) or \
        (isinstance(f, ast.Attribute) and f.attr == "from_config")


def _stack_uses_outside_the_adapter(path: Path) -> list[str]:
    """`x.stack` / `x._stack` anywhere, and the name `stack` used other than handed on (`_hands_on`)."""
    tree = _tree(path)
    passed = {id(arg) for node in ast.walk(tree) if isinstance(node, ast.Call) and _hands_on(node)
              for arg in node.args}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in ("stack", "_stack"):
            out.append(f"{path.name}:{node.lineno}: .{node.attr}")
        elif isinstance(node, ast.Name) and node.id == "stack" and isinstance(node.ctx, ast.Load) \
                and id(node) not in passed:
            out.append(f"{path.name}:{node.lineno}: stack used directly")
    return out


def test_no_other_module_of_the_package_touches_the_stack():
    """GIVEN every module of flightstack/mavlink but the adapter THEN none reads the stack: the FlightStack given to
    attach_endpoint / MavlinkEndpoint is only handed on, to VehicleView in the end."""
    found = [hit for path in sorted(PKG.glob("*.py")) if path != VIEW for hit in _stack_uses_outside_the_adapter(path)]
    assert found == []


def test_the_package_probes_nothing_with_hasattr():
    """What the endpoint needs of the vehicle and the ground-station source it gets explicitly: no hasattr."""
    found = [f"{path.name}:{node.lineno}" for path in sorted(PKG.glob("*.py")) for node in ast.walk(_tree(path))
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "hasattr"]
    assert found == []


def test_a_message_routed_by_two_parts_is_refused_when_the_table_is_built():
    """GIVEN two parts of the endpoint that both claim HEARTBEAT WHEN their routes are merged THEN it raises: one
    part cannot silently replace another's handler (and its access class)."""
    def handler(link, msg, now):
        return None

    one = {"HEARTBEAT": Route(handler, Access.AUTHORITY)}
    other = {"HEARTBEAT": Route(handler, Access.READ_ONLY)}
    with pytest.raises(ValueError, match="HEARTBEAT"):
        _merged(one, other)
    assert _merged(one, {"PING": Route(handler, Access.READ_ONLY)}).keys() == {"HEARTBEAT", "PING"}
