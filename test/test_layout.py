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
        if (n := len(p.read_text().splitlines())) > 800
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
