# Copyright 2026 rw_allocator maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The layers of the package, read from its import graph (every import, also inside functions).

``geometry <- allocation <- control <- config <- runtime <- {sim, bag} <- {ros, campaign} <-
tools``: a module may import its own layer and the layers before it, never one after it;
``sim`` and ``bag`` do not import each other, nor ``ros`` and ``campaign``; only ``ros/``
imports rclpy or ROS message packages, only ``campaign/`` the campaign extra (bokeh, dask,
distributed, pandas, pyarrow), so that the node never pays for it; the module graph has no
cycle. The checker is tested on a planted tree too, so that it cannot pass
by finding nothing.
"""

import ast
import inspect
from pathlib import Path
import subprocess
import sys
import textwrap
from typing import Dict, List, Set

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = 'rw_allocator'

#: Layer rank: a module may import a layer of lower rank, or its own layer.
LAYERS = {'geometry': 0, 'allocation': 1, 'control': 2, 'config': 3, 'runtime': 4,
          'sim': 5, 'bag': 5, 'ros': 6, 'campaign': 6, 'tools': 7}

#: The packages of the campaign extra, imported by ``campaign/`` alone.
CAMPAIGN_EXTRA = ('bokeh', 'dask', 'distributed', 'pandas', 'pyarrow')

#: What the package's top level (``__init__``, ``__main__``) may import.
TOP_LEVEL = {'__init__': {'geometry', 'allocation', 'control'}, '__main__': {'tools'}}


def is_ros_module(name: str) -> bool:
    """Tell whether a module is rclpy, rcl*, rmw*, rosidl*, launch*, ament* or an interface."""
    top = name.partition('.')[0]
    return (top.startswith(('rclpy', 'rcl', 'rosidl', 'rmw', 'launch', 'ament_index'))
            or top.endswith(('_msgs', '_srvs', '_interfaces', '_actions')))


def module_name(root: Path, path: Path) -> str:
    rel = path.relative_to(root).with_suffix('')
    parts = list(rel.parts)
    if parts[-1] == '__init__':
        parts = parts[:-1]
    return '.'.join(parts)


def import_graph(root: Path, package: str = PACKAGE) -> Dict[str, Set[str]]:
    """
    Read every import of every module of a package.

    :param root: the folder that holds the package folder
    :param package: the package name
    :return: {module: {imported module names (absolute)}}
    """
    graph: Dict[str, Set[str]] = {}
    for path in sorted((root / package).rglob('*.py')):
        name = module_name(root, path)
        is_pkg = path.name == '__init__.py'
        base = name.split('.') if is_pkg else name.split('.')[:-1]
        found: Set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    mod = '.'.join(base[:len(base) - node.level + 1] + (
                        [node.module] if node.module else []))
                else:
                    mod = node.module or ''
                found.add(mod)
                # 'from rw_allocator.bag import replay' may name a submodule
                for a in node.names:
                    if (root / Path(*mod.split('.')) / a.name).with_suffix('.py').exists() or (
                            root / Path(*mod.split('.')) / a.name / '__init__.py').exists():
                        found.add(f'{mod}.{a.name}')
        graph[name] = found
    return graph


def layer_of(module: str) -> str:
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else '__init__'


def violations(graph: Dict[str, Set[str]], package: str = PACKAGE) -> List[str]:
    """
    List every layering rule an import graph breaks.

    :param graph: as :func:`import_graph` returns it
    :param package: the package name
    :return: one line per violation (empty: the graph is layered)
    """
    bad = []
    for mod, imports in sorted(graph.items()):
        src = layer_of(mod)
        for imp in sorted(imports):
            if is_ros_module(imp) and src != 'ros':
                bad.append(f'{mod} imports {imp}: only {package}.ros may import ROS modules')
            if imp.partition('.')[0] in CAMPAIGN_EXTRA and src != 'campaign':
                bad.append(f'{mod} imports {imp}: only {package}.campaign may import the '
                           f'campaign extra')
            if not imp.startswith(package + '.'):
                continue
            dst = layer_of(imp)
            if dst in ('__init__', '__main__'):
                bad.append(f'{mod} imports the package top level {imp}')
                continue
            if src in TOP_LEVEL or mod == package:
                allowed = TOP_LEVEL.get(src, TOP_LEVEL['__init__'])
                if dst not in allowed:
                    bad.append(f'{mod} (top level) imports {imp}')
                continue
            if src not in LAYERS or dst not in LAYERS:
                bad.append(f'{mod} imports {imp}: {src!r} or {dst!r} is not a known layer')
            elif dst != src and LAYERS[dst] >= LAYERS[src]:
                bad.append(f'{mod} ({src}) imports {imp} ({dst}): a layer may only import '
                           f'the layers before it')
    for cycle in cycles(graph):
        bad.append('import cycle: ' + ' -> '.join(cycle + cycle[:1]))
    return bad


def cycles(graph: Dict[str, Set[str]]) -> List[List[str]]:
    """Return the strongly connected components of more than one module (Tarjan)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on: Set[str] = set()
    out: List[List[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_module_belongs_to_a_layer():
    graph = import_graph(ROOT)
    stray = sorted(m for m in graph if layer_of(m) not in LAYERS and m != PACKAGE
                   and layer_of(m) not in TOP_LEVEL)
    assert not stray, f'modules outside the layers {sorted(LAYERS)}: {stray}'
    assert {layer_of(m) for m in graph} >= set(LAYERS), 'a layer has no module'


def test_the_package_is_layered():
    bad = violations(import_graph(ROOT))
    assert not bad, 'layering violations:\n' + '\n'.join(bad)


def _plant(tmp_path: Path, files: Dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / PACKAGE / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    for layer in LAYERS:
        (tmp_path / PACKAGE / layer).mkdir(parents=True, exist_ok=True)
        (tmp_path / PACKAGE / layer / '__init__.py').touch()
    (tmp_path / PACKAGE / '__init__.py').touch()
    return tmp_path


@pytest.mark.parametrize('files, expected', [
    # geometry reaching up into the runtime
    ({'geometry/bad.py': 'from rw_allocator.runtime.status import x\n'},
     'rw_allocator.geometry.bad (geometry) imports rw_allocator.runtime.status (runtime)'),
    # an upward import hidden inside a function
    ({'allocation/bad.py': 'def f():\n    import rw_allocator.control.step\n'},
     'rw_allocator.allocation.bad (allocation) imports rw_allocator.control.step (control)'),
    # a relative import upward
    ({'control/bad.py': 'from ..config import table\n'},
     'rw_allocator.control.bad (control) imports rw_allocator.config'),
    # rclpy outside ros/
    ({'runtime/bad.py': 'import rclpy\n'},
     'rw_allocator.runtime.bad imports rclpy: only rw_allocator.ros may import ROS modules'),
    # a message package outside ros/
    ({'tools/bad.py': 'from std_msgs.msg import Float64MultiArray\n'},
     'rw_allocator.tools.bad imports std_msgs.msg'),
    # sim and bag are siblings
    ({'sim/bad.py': 'from rw_allocator.bag import io\n'},
     'rw_allocator.sim.bad (sim) imports rw_allocator.bag'),
    # so are ros and campaign
    ({'ros/bad.py': 'from rw_allocator.campaign import engine\n'},
     'rw_allocator.ros.bad (ros) imports rw_allocator.campaign'),
    # the campaign extra outside campaign/
    ({'sim/bad.py': 'def f():\n    import pandas\n'},
     'rw_allocator.sim.bad imports pandas: only rw_allocator.campaign may import the campaign'),
    # a cycle inside one layer
    ({'allocation/a.py': 'from rw_allocator.allocation import b\n',
      'allocation/b.py': 'from rw_allocator.allocation import a\n'},
     'import cycle: rw_allocator.allocation.a -> rw_allocator.allocation.b'),
])
def test_a_planted_violation_is_found(tmp_path, files, expected):
    root = _plant(tmp_path, files)
    bad = violations(import_graph(root))
    assert any(expected in line for line in bad), bad


def test_a_clean_planted_tree_passes(tmp_path):
    root = _plant(tmp_path, {
        'geometry/a.py': 'import numpy\n',
        'allocation/b.py': 'from rw_allocator.geometry import a\n',
        'ros/c.py': 'import rclpy\nfrom rw_allocator.allocation import b\n',
        'tools/d.py': 'from rw_allocator.ros import c\n'})
    assert violations(import_graph(root)) == []


# Runs in a fresh interpreter, so modules imported by other tests cannot hide or fake a leak.
# Exit code 0: clean; 3: a ROS module was loaded, 4: a package of the campaign extra (listed
# on stdout); anything else: an import failed (traceback on stderr).
CHECK = textwrap.dedent("""
    import importlib
    import pkgutil
    import sys

    import rw_allocator

    imported = ['rw_allocator']
    for info in pkgutil.walk_packages(rw_allocator.__path__, 'rw_allocator.'):
        if info.name.startswith(('rw_allocator.ros', 'rw_allocator.tools',
                                 'rw_allocator.campaign')):
            continue
        importlib.import_module(info.name)
        imported.append(info.name)
    print('imported:', ' '.join(imported))

    extra = sorted(name for name in sys.modules
                   if name.partition('.')[0] in CAMPAIGN_EXTRA)
    if extra:
        print('campaign packages loaded below campaign/:', ' '.join(extra))
        sys.exit(4)
    leaked = sorted(name for name in sys.modules if is_ros_module(name))
    if leaked:
        packages = sorted({name.partition('.')[0] for name in leaked})
        print('ROS packages loaded below ros/:', ' '.join(packages))
        sys.exit(3)
""")


def test_the_layers_below_ros_import_no_ros_module_at_run_time():
    # the same predicate as the static check, so both say the same about what is ROS
    script = (textwrap.dedent(inspect.getsource(is_ros_module))
              + f'CAMPAIGN_EXTRA = {CAMPAIGN_EXTRA!r}\n' + CHECK)
    proc = subprocess.run(
        [sys.executable, '-c', script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (
        'importing the layers below ros/ in a fresh interpreter failed or loaded ROS modules '
        f'(rc={proc.returncode}):\n{proc.stdout}{proc.stderr}')
    assert 'rw_allocator.runtime.allocator_runtime' in proc.stdout, proc.stdout
