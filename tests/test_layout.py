"""The folders say the design: one-way imports between the rooms, pymavlink at the edge only, no cycles.

The rooms (README, *The house*): ``sitl.physics`` (the plant), ``sitl.sensors`` (the sensor models,
a library on the plant's side), ``sitl`` (the run-time loop and its tools), ``autopilot`` (the flight controller), ``autopilot.design`` (offline design from the
plant), ``autopilot.mavlink`` (the MAVLink edge), ``autopilot.campaign`` (Monte Carlo flights),
``sitl_testing`` (the test kit for users' integration tests: a client of the emulator, on the
MAVLink edge too).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, skip_main: bool = False) -> set[str]:
    """Project modules ``path`` imports, at any depth of its code except a ``__main__`` guard (and,
    with ``skip_main``, a command-line ``main()`` function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    pkg = _module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" else _module_name(path)
    out: set[str] = set()

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Compare)
                    and isinstance(child.test.left, ast.Name) and child.test.left.id == "__name__"):
                continue                    # ``if __name__ == "__main__":`` runs the module as a program
            if skip_main and isinstance(child, ast.FunctionDef) and child.name == "main":
                continue
            if isinstance(child, ast.Import):
                out.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = pkg.split(".")
                    up = up[:len(up) - (child.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                out.add(base)
                out.update(f"{base}.{a.name}" for a in child.names)
            visit(child)
    visit(tree)
    return {m for m in out if m.split(".")[0] in ("sitl", "autopilot", "sitl_testing", "pymavlink")}


def _modules(*pkgs) -> dict[str, Path]:
    return {_module_name(p): p for pkg in pkgs for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _modules("sitl", "autopilot", "sitl_testing")
KNOWN = set(MODULES)


def _project_imports(name: str, skip_main: bool = False) -> set[str]:
    """The project modules ``name`` imports (a ``from pkg import mod`` counts as ``pkg.mod``)."""
    return {m for m in _imports(MODULES[name], skip_main) if m in KNOWN and m != name}


def test_the_layout_has_its_rooms():
    for room in ("sitl/physics", "sitl/sensors", "sitl/tools", "autopilot/design", "autopilot/mavlink", "autopilot/campaign",
                 "sitl_testing"):
        assert (ROOT / room / "__init__.py").is_file(), room


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("sitl")))
def test_sitl_never_imports_autopilot(name):
    bad = [m for m in _imports(MODULES[name]) if m.split(".")[0] == "autopilot"]
    assert not bad, f"{name} imports {bad}"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("sitl.physics")))
def test_the_plant_does_not_know_the_loop(name):
    """The plant is pure: it imports only itself, the shared JIT switch and the controller contract's
    data types (the vehicle samples its truth as a :class:`sitl.controller.TruthSample`); a module's
    command-line ``main()`` (``python -m sitl.physics.propeller``) may use the option helpers."""
    bad = [m for m in _project_imports(name, skip_main=True)
           if not (m.startswith("sitl.physics") or m in ("sitl._jit", "sitl.controller"))]
    assert not bad, f"{name} imports {bad}"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("sitl.sensors")))
def test_the_sensors_do_not_know_the_loop(name):
    """The sensor models take the truth as arguments: they import themselves, the plant's pieces
    (parameters, the atmosphere), the geodesy and the shared JIT switch (their compiled tick), not
    the loop; and the plant does not import them."""
    allowed = ("sitl.sensors", "sitl.physics", "sitl.geodesy", "sitl._jit")
    bad = [m for m in _project_imports(name) if not m.startswith(allowed)]
    assert not bad, f"{name} imports {bad}"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_pymavlink_lives_at_the_mavlink_edge(name):
    uses = any(m.split(".")[0] == "pymavlink" for m in _imports(MODULES[name]))
    edge = name.startswith(("autopilot.mavlink", "sitl_testing")) or name == "sitl.__main__"
    assert edge or not uses, f"{name} imports pymavlink"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("autopilot.design")))
def test_the_design_tools_do_not_know_the_mavlink_edge(name):
    bad = [m for m in _project_imports(name) if m.startswith(("autopilot.mavlink", "autopilot.campaign"))]
    assert not bad, f"{name} imports {bad}"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.split(".")[0] in ("sitl", "autopilot")))
def test_the_emulator_does_not_know_the_test_kit(name):
    """The kit drives the emulator from outside (a subprocess, or the same loop in process); nothing
    of the emulator or the autopilot imports it."""
    bad = [m for m in _imports(MODULES[name]) if m.split(".")[0] == "sitl_testing"]
    assert not bad, f"{name} imports {bad}"


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("sitl_testing")))
def test_the_test_kit_talks_to_the_emulator_only_through_its_command_line_and_loop(name):
    """The kit reaches the emulator by its command line and control protocol; in process, by what
    ``python -m sitl`` itself builds (sitl.__main__, sitl.loop, sitl.cli): not the autopilot's insides."""
    allowed = ("sitl.__main__", "sitl.loop", "sitl.cli", "sitl_testing")
    bad = [m for m in _project_imports(name) if m != "sitl" and not m.startswith(allowed)]
    assert not bad, f"{name} imports {bad}"


#: the modules that host the controller and its MAVLink face together (what the loop runs)
HOSTS = {"autopilot.embedded"}


@pytest.mark.parametrize("name", sorted(m for m in MODULES if m.startswith("autopilot.") and m.count(".") == 1))
def test_the_flight_controller_does_not_know_the_mavlink_edge(name):
    """The core, guidance, missions and the headless driver run without MAVLink; only the host joins them."""
    bad = [m for m in _project_imports(name) if m.startswith("autopilot.mavlink")]
    assert name in HOSTS or not bad, f"{name} imports {bad}"


def test_no_import_cycles():
    graph = {m: _project_imports(m) for m in MODULES}
    # a package's __init__ is imported by its modules implicitly; only explicit edges count
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n):] + [n]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if n not in state:
                dfs(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m)
