"""The package layout holds: a ROS-free core, few flat modules, no giant module."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / 'terrain_som'
FORBIDDEN = ('rclpy', 'rcl_interfaces', 'rosbags', 'rosidl', 'builtin_interfaces')


def _modules(sub: str) -> list[str]:
    root = PACKAGE / sub
    return sorted(
        'terrain_som.'
        + '.'.join(p.relative_to(PACKAGE).with_suffix('').parts).removesuffix('.__init__')
        for p in root.rglob('*.py')
    )


def _ros_modules_after_import(modules: list[str]) -> list[str]:
    code = (
        'import importlib, json, sys\n'
        f'for m in {modules!r}:\n'
        '    importlib.import_module(m)\n'
        'print(json.dumps(sorted(sys.modules)))\n'
    )
    out = subprocess.run(
        [sys.executable, '-c', code],
        check=True,
        capture_output=True,
        text=True,
        cwd=PACKAGE.parent,
    )
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    return [m for m in loaded if m.split('.')[0] in FORBIDDEN or m.split('.')[0].endswith('_msgs')]


def test_core_imports_no_ros():
    modules = _modules('core')
    assert len(modules) >= 20, modules  # the walk found the core
    assert _ros_modules_after_import(modules) == []


def test_eval_imports_no_ros():
    assert _ros_modules_after_import(_modules('eval')) == []


def test_the_checker_sees_ros_when_it_is_imported():
    assert 'rclpy' in _ros_modules_after_import(['terrain_som.ros.nodes.base'])


def test_few_flat_modules_and_none_too_long():
    flat = sorted(p.name for p in PACKAGE.glob('*.py'))
    assert len(flat) <= 5, flat
    long = {
        str(p.relative_to(PACKAGE)): n
        for p in PACKAGE.rglob('*.py')
        if (n := len(p.read_text().splitlines())) > 600
    }
    assert long == {}


def test_no_module_probes_which_som_class_it_holds():
    """Both SOM classes have the model interface: no getattr with a default for it."""
    import re

    names = ('raw_prototypes', 'prediction_table', 'scaler_', 'is_fitted', 'feature_space')
    probe = re.compile(r"getattr\([^)]*'(" + '|'.join(names) + r")'")
    found = [
        f'{p.relative_to(PACKAGE)}: {m.group(0)}'
        for p in PACKAGE.rglob('*.py')
        for m in probe.finditer(p.read_text())
    ]
    assert not found, found


def _imports(path: Path):
    """(module imported, names taken from it) of every import statement in ``path``."""
    import ast

    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, ()
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            yield node.module, tuple(a.name for a in node.names)


def _is_ros(module: str) -> bool:
    top = module.split('.')[0]
    return module.startswith('terrain_som.ros') or top in FORBIDDEN or top.endswith('_msgs')


def test_no_reach_ins_across_layers():
    """Statically, at any depth (lazy imports too):

    - no module imports another module's ``_private`` name (or a ``_private`` module of
      terrain_som): what others need is public;
    - ``core``, ``sim`` and ``eval`` import nothing of ``terrain_som.ros`` or of ROS
      (the topic contract they share is :mod:`terrain_som.contract`);
    - ``apps`` (and the rest of the package) import nothing of ``test/``.
    """
    tests = {p.stem for p in (PACKAGE.parent / 'test').glob('*.py')} | {'test', 'tests'}
    found = []
    for path in sorted(PACKAGE.rglob('*.py')):
        rel = path.relative_to(PACKAGE)
        for module, names in _imports(path):
            private = [n for n in names if n.startswith('_') and not n.startswith('__')]
            if module.startswith('terrain_som') and (
                private or any(p.startswith('_') for p in module.split('.')[1:])
            ):
                found.append(f'{rel}: private {module} {private}')
            if rel.parts[0] in ('core', 'sim', 'eval') and _is_ros(module):
                found.append(f'{rel}: {rel.parts[0]} imports {module}')
            if module.split('.')[0] in tests:
                found.append(f'{rel}: imports test module {module}')
    assert not found, '\n'.join(found)


def test_the_reach_in_check_sees_a_private_import(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text('def f():\n    from terrain_som.sim.world import _hidden\n    import rclpy\n')
    assert list(_imports(bad)) == [('terrain_som.sim.world', ('_hidden',)), ('rclpy', ())]
    assert _is_ros('rclpy') and _is_ros('nav_msgs.msg') and _is_ros('terrain_som.ros.bag')
    assert not _is_ros('terrain_som.contract')
