"""The package is a real ament_python package: package.xml, entry points, params file, CLI."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from terrain_som import cli
from terrain_som.ros import params

ROOT = Path(__file__).resolve().parent.parent


def test_package_xml_parses_as_ament_python():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / 'package.xml'))
    pkg.validate()
    assert pkg.name == 'terrain_som'
    assert pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_python'
    deps = {d.name for d in pkg.exec_depends + pkg.build_export_depends}
    for key in (
        'rclpy',
        'sensor_msgs',
        'nav_msgs',
        'geometry_msgs',
        'std_msgs',
        'python3-numpy',
        'python3-sklearn',
        'python3-numba',
        'lifecycle_msgs',
        'std_srvs',
    ):
        assert key in deps, key
    # OpenCV is the tests' colour-conversion oracle; the package itself never imports cv2.
    assert 'python3-opencv' in {d.name for d in pkg.test_depends}
    assert str(pkg.licenses[0]) == 'Apache-2.0'


#: Import name -> rosdep key, for what the package imports outside the ROS message packages.
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'sklearn': 'python3-sklearn',
    'yaml': 'python3-yaml',
    'numba': 'python3-numba',
    'skimage': 'python3-skimage',
    'matplotlib': 'python3-matplotlib',
    'tqdm': 'python3-tqdm',
    'rosbags': 'python3-rosbags-pip',
    'imufusion': 'python3-imufusion-pip',
    'tf2_ros': 'tf2_ros_py',
}
#: Imported but not declared, and why.
UNDECLARED = {
    'threadpoolctl': 'installed with scikit-learn (its dependency)',
    'compression': "Python 3.14's zstd; rosbags' own fallback order",
    'backports': 'backports.zstd, a dependency of rosbags',
    'lz4': 'lz4-compressed MCAP chunks only, as rosbags (a dependency of rosbags)',
    'minisom': 'the timing peer of bench som and evaluate, a test extra; skipped without it',
}


def test_package_xml_declares_every_import():
    """Every third-party and ROS module the package imports has its key in package.xml."""
    import ast

    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / 'package.xml'))
    declared = {d.name for d in pkg.exec_depends + pkg.build_export_depends}
    imported = set()
    for path in (ROOT / 'terrain_som').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split('.')[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split('.')[0])
    imported -= set(sys.stdlib_module_names) | {'terrain_som'}
    assert 'cv2' not in imported
    missing = {m for m in imported - set(UNDECLARED) if ROSDEP_KEYS.get(m, m) not in declared}
    assert not missing, missing
    assert 'launch_ros' in declared  # the launch file's


def test_params_file_matches_declarations():
    doc = yaml.safe_load((ROOT / 'config' / 'terrain_som.yaml').read_text())
    shared = set(doc['/**']['ros__parameters'])
    for node, specs in params.SPECS.items():
        # '/**/<node>': the section applies under any namespace (-r __ns:=/hexapod)
        assert node not in doc
        own = set(doc[params.node_section(node)]['ros__parameters'])
        declared = {s.name for s in specs}
        # every declared parameter has a default, every node-section key is declared
        assert declared <= own | shared, (node, declared - own - shared)
        assert own <= declared, (node, own - declared)
        assert params.validate(node, params.load_defaults(node)) == []
    used_shared = set().union(*({s.name for s in specs} for specs in params.SPECS.values()))
    assert shared <= used_shared


@pytest.mark.parametrize(
    'node,values,needle',
    [
        ('feature_node', {'resolution': -0.1}, "'resolution'"),
        ('costmap_node', {'cost_min': 15.0, 'cost_max': 9.0}, 'cost_min must be smaller'),
        ('learner_node', {'rows': 0}, "'rows' = 0 is outside the allowed range [1, 1000]"),
        ('proprioception_node', {'window_length': 0.0}, "'window_length'"),
        ('costmap_node', {'novelty_policy': 'ignore'}, 'not one of unknown, max'),
        ('planner_node', {'cost_min': float('nan')}, 'must be finite'),
        ('feature_node', {'min_range': 3.0}, 'min_range must be smaller than max_range'),
        ('feature_node', {'min_range': -0.1}, "'min_range' = -0.1 is outside"),
        ('proprioception_node', {'stream_timeout': 0.0}, "'stream_timeout' = 0.0 is outside"),
        ('learner_node', {'pairing_wait': 0.0}, "'pairing_wait' = 0.0 is outside"),
    ],
)
def test_bad_parameters_are_refused_with_their_name(node, values, needle):
    merged = {**params.load_defaults(node), **values}
    errors = params.validate(node, merged)
    assert errors and needle in ' '.join(errors)


def test_console_scripts_cover_every_node_and_the_cli():
    text = (ROOT / 'setup.py').read_text()
    for exe in (
        'feature_node',
        'proprioception_node',
        'learner_node',
        'costmap_node',
        'planner_node',
        'terrain_som',
    ):
        assert f"'{exe} = terrain_som." in text


def test_every_command_is_the_cli_module_of_its_name():
    assert {c: m for c, (m, _) in cli.COMMANDS.items()} == {
        c: f'terrain_som.cli.{c}' for c in cli.COMMANDS
    }


def test_cli_help_and_unknown_command(capsys):
    assert cli.main(['--help']) == 0
    out = capsys.readouterr().out
    for command in cli.COMMANDS:
        assert command in out
    with pytest.raises(SystemExit) as e:
        cli.main(['frobnicate'])
    assert e.value.code == 2


def test_python_dash_m_runs_the_cli():
    r = subprocess.run(
        [sys.executable, '-m', 'terrain_som', '--version'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and r.stdout.strip() == __import__('terrain_som').__version__


def test_cli_entry_point_is_on_the_venv_path():
    exe = Path(sys.executable).parent / 'terrain_som'
    assert exe.exists(), 'pip install -e . must put terrain_som next to the venv python'
    r = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and 'simulate' in r.stdout


def test_colcon_build_installs_a_runnable_package(tmp_path):
    colcon = shutil.which('colcon', path=str(Path(sys.executable).parent)) or shutil.which(
        'colcon'
    )
    if colcon is None:
        pytest.fail('colcon not installed (colcon-common-extensions is in the test extra)')
    src = tmp_path / 'ws' / 'src' / 'terrain_som'
    files = subprocess.run(
        ['git', 'ls-files', '-co', '--exclude-standard'],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for f in files:
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    ws = tmp_path / 'ws'
    env = {k: v for k, v in os.environ.items() if not k.startswith(('AMENT_', 'COLCON_'))}
    env['PATH'] = str(Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    r = subprocess.run(
        [colcon, 'build', '--packages-select', 'terrain_som'],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    lib = ws / 'install' / 'terrain_som' / 'lib' / 'terrain_som'
    assert sorted(p.name for p in lib.iterdir()) == sorted(
        [
            'feature_node',
            'proprioception_node',
            'learner_node',
            'costmap_node',
            'planner_node',
            'terrain_som',
        ]
    )
    script = (
        'source install/setup.bash && '
        'install/terrain_som/lib/terrain_som/terrain_som --version && '
        'python -c "from ament_index_python.packages import get_package_share_directory as g;'
        " import os; d = g('terrain_som'); print(d);"
        " print(os.path.isfile(os.path.join(d, 'config', 'terrain_som.yaml')))\""
    )
    r = subprocess.run(
        ['bash', '-c', script], cwd=ws, env=env, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.split()
    assert lines[0] == __import__('terrain_som').__version__
    assert lines[1] == str(ws / 'install' / 'terrain_som' / 'share' / 'terrain_som')
    assert lines[2] == 'True'


def test_parameter_reference_is_generated_from_the_declarations():
    """docs/parameters.md is `terrain_som params`: regenerate it when a parameter changes."""
    from terrain_som.ros import params_reference

    text = (ROOT / 'docs' / 'parameters.md').read_text()
    assert text == params_reference.markdown(), 'run: terrain_som params > docs/parameters.md'
    for node, specs in params.SPECS.items():
        section = text.split(f'## {node}\n', 1)[1].split('\n## ', 1)[0]
        for spec in specs:
            row = next(r for r in section.splitlines() if r.startswith(f'| `{spec.name}`'))
            assert ('read-only' in row) == spec.read_only, (node, spec.name)
