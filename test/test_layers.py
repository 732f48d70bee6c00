"""The package's layers: every import runs down (or within its own layer), no module imports
itself back through others, and the core reads no file and runs no solver.

The layers, lowest first, are :data:`LAYERS`; each package's ``__init__`` docstring says what
it holds and what it may import. Every import counts, also one inside a function (a lazy
import is an arrow too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS = ('derg_ros.core', 'derg_msgs_py', 'derg_ros.radio', 'derg_ros.config',
          'derg_ros.design', 'derg_ros.runtime', 'derg_ros.crazyflie', 'derg_ros.sim',
          'derg_ros.campaign', 'derg_ros.tools', 'derg_ros.nodes')
"""Lowest first: a module may import its own layer and those before it."""

CORE_FORBIDDEN = ('yaml', 'cvxpy', 'clarabel', 'rclpy', 'matplotlib', 'mcap', 'dask',
                  'scipy.optimize', 'derg_msgs_py')
"""What the core never imports: configuration files, solvers, ROS, plots, logs."""

ROS_LAYERS = ('derg_msgs_py', 'derg_ros.nodes')
"""The only layers that import rclpy or ROS messages."""

ROS_MODULES = ('rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'diagnostic_msgs',
               'visualization_msgs', 'rcl_interfaces', 'builtin_interfaces')


def modules(root: Path, packages: tuple[str, ...] = ('derg_ros', 'derg_msgs_py')
            ) -> dict[str, Path]:
    """Dotted module name -> file, for every .py of ``packages`` under ``root``."""
    out = {}
    for package in packages:
        for path in sorted((root / package).rglob('*.py')):
            parts = path.relative_to(root).with_suffix('').parts
            name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
            out[name] = path
    return out


def imports_of(path: Path, known: dict[str, Path]) -> set[str]:
    """Every module ``path`` imports (at any depth of its code): the package modules as
    dotted names of ``known`` (``from a import b`` of a module b counts as ``a.b``), and
    other modules by their full dotted name."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            subs = [f'{node.module}.{alias.name}' for alias in node.names]
            found = [s for s in subs if s in known]
            out.update(found)
            if len(found) < len(subs):
                out.add(node.module)
    return out


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` of the layer holding ``module`` (None: not in one)."""
    for k, layer in enumerate(LAYERS):
        if module == layer or module.startswith(layer + '.'):
            return k
    return None


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """'a -> b' for every import of a layer above its importer's, or of a module in no
    layer (the package root excepted)."""
    bad = []
    for module, targets in sorted(graph.items()):
        own = layer_of(module)
        for target in sorted(targets):
            if not target.startswith(('derg_ros', 'derg_msgs_py')) or target == 'derg_ros':
                continue
            theirs = layer_of(target)
            if own is None or theirs is None or theirs > own:
                bad.append(f'{module} -> {target}')
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def package_graph(root: Path = ROOT) -> dict[str, set[str]]:
    known = modules(root)
    return {name: imports_of(path, known) - {name} for name, path in known.items()}


@pytest.fixture(scope='module')
def graph() -> dict[str, set[str]]:
    return package_graph()


def test_every_import_runs_down_the_layers(graph):
    assert upward_imports(graph) == []


def test_no_module_imports_itself_back(graph):
    assert cycles(graph) == []


def test_every_module_is_in_a_layer(graph):
    assert [m for m in graph if m != 'derg_ros' and layer_of(m) is None] == []


def test_the_core_reads_no_file_and_runs_no_solver(graph):
    core = {m: t for m, t in graph.items() if layer_of(m) == 0}
    bad = [f'{m} -> {t}' for m, targets in sorted(core.items()) for t in sorted(targets)
           if t.startswith(CORE_FORBIDDEN)]
    assert bad == []
    opened = [m for m in core if 'open(' in modules(ROOT)[m].read_text()]
    assert opened == []


def test_only_the_ros_layers_import_ros(graph):
    bad = [f'{m} -> {t}' for m, targets in sorted(graph.items()) for t in sorted(targets)
           if t.split('.')[0] in ROS_MODULES and not m.startswith(ROS_LAYERS)]
    assert bad == []


def test_each_package_says_what_it_holds_and_may_import():
    for layer in LAYERS:
        init = ROOT / Path(*layer.split('.')) / '__init__.py'
        doc = ast.get_docstring(ast.parse(init.read_text())) or ''
        assert 'May import' in doc, f'{init}: its docstring names no rule'


def test_the_checks_find_an_upward_import_and_a_cycle(tmp_path):
    """The rules above can fail: a core module that imports a node, and two radio modules
    that import each other."""
    for folder in ('derg_ros', 'derg_ros/core', 'derg_ros/radio', 'derg_ros/nodes'):
        (tmp_path / folder).mkdir(parents=True, exist_ok=True)
        (tmp_path / folder / '__init__.py').write_text('')
    (tmp_path / 'derg_ros/core/model.py').write_text('from derg_ros.nodes import sim_world\n')
    (tmp_path / 'derg_ros/nodes/sim_world.py').write_text('import numpy\n')
    (tmp_path / 'derg_ros/radio/a.py').write_text('def f():\n    from derg_ros.radio import b\n')
    (tmp_path / 'derg_ros/radio/b.py').write_text('from derg_ros.radio.a import f\n')
    toy = {name: imports_of(path, modules(tmp_path, ('derg_ros',))) - {name}
           for name, path in modules(tmp_path, ('derg_ros',)).items()}
    assert upward_imports(toy) == ['derg_ros.core.model -> derg_ros.nodes.sim_world']
    assert cycles(toy) == [['derg_ros.radio.a', 'derg_ros.radio.b']]


def test_every_console_script_names_a_function_that_exists():
    """setup.py's entry points follow the modules they name (a moved module breaks
    ``ros2 run`` only at install time otherwise)."""
    import importlib
    import re
    scripts = re.findall(r"'(\w+) = ([\w.]+):(\w+)'", (ROOT / 'setup.py').read_text())
    assert len(scripts) >= 12
    for exe, module, function in scripts:
        assert callable(getattr(importlib.import_module(module), function, None)), exe


MODULE_LINES = 350
"""The most lines a module of the package may hold."""
FUNCTION_LINES = 80
"""The most lines (docstring included) a function or method may hold."""


def oversized(root: Path) -> list[str]:
    """Every module of :func:`modules` under ``root`` over :data:`MODULE_LINES` and every
    function over :data:`FUNCTION_LINES`, as 'file: what (lines)'."""
    out = []
    for path in modules(root).values():
        text = path.read_text()
        lines = len(text.splitlines())
        if lines > MODULE_LINES:
            out.append(f'{path.relative_to(root)}: module ({lines})')
        for node in ast.walk(ast.parse(text, str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > FUNCTION_LINES:
                    out.append(f'{path.relative_to(root)}: {node.name} ({length})')
    return out


def test_no_module_or_function_is_longer_than_a_reader_can_hold():
    assert oversized(ROOT) == []


def test_the_size_check_finds_a_long_module_and_a_long_function(tmp_path):
    (tmp_path / 'derg_ros').mkdir()
    body = ''.join(f'    x{k} = {k}\n' for k in range(FUNCTION_LINES))
    (tmp_path / 'derg_ros' / 'long.py').write_text(
        'def f():\n' + body + '\n' * (MODULE_LINES - FUNCTION_LINES))
    (tmp_path / 'derg_msgs_py').mkdir()
    assert oversized(tmp_path) == ['derg_ros/long.py: module (351)',
                                   'derg_ros/long.py: f (81)']


def test_every_node_of_the_graph_derives_from_graph_node():
    """run_node reads what a node declares (hosted nodes, duplicates, teardown bound, tick
    timer, compile_tick) from GraphNode's attributes, never by looking for them: so no
    node class but GraphNode derives from rclpy's Node directly."""
    direct = []
    for name, path in modules(ROOT, ('derg_ros',)).items():
        if not name.startswith('derg_ros.nodes'):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef) and any(
                    isinstance(b, ast.Name) and b.id == 'Node' for b in node.bases):
                direct.append(f'{name}.{node.name}')
    assert direct == ['derg_ros.nodes.graph_node.GraphNode']
