"""Test-session set-up: an isolated ROS 2 graph for every test run.

Each run gets its own ROS_DOMAIN_ID (derived from the process id) and discovery limited
to localhost, so parallel runs and other ROS graphs on the machine never cross-talk.
This must happen before any test imports rclpy.
"""

import os
import tempfile

os.environ['ROS_DOMAIN_ID'] = str(10 + os.getpid() % 90)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='terrain_som_roslog_'))
os.environ.pop('ROS_LOCALHOST_ONLY', None)

import gc  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope='module')
def _free_ros_graphs():
    """Collect a module's finished ROS graphs before the next module starts.

    A Fast DDS participant lives until its rclpy Context is garbage-collected, not when
    the context is shut down; graphs held in reference cycles (an exception's traceback
    and its frames, a fixture's closures) would otherwise stay visible to the next
    module's graph checks (seen: the five node names of test_reliability's graph in
    test_compose's `ros2 node list` equivalent).
    """
    yield
    gc.collect()


@pytest.fixture(autouse=True)
def _no_run_outlives_its_test():
    """A failed test must not leave a ``terrain_som run`` child in the next test's graph."""
    yield
    from runproc import kill_leftovers

    kill_leftovers()


# -- how long each group took (printed at the end of every run) -------------------------
_GROUP_SECONDS: dict[str, float] = {}


def pytest_runtest_logreport(report) -> None:
    """Sum setup + call + teardown time per test module (a group)."""
    group = report.nodeid.split('::', 1)[0]
    _GROUP_SECONDS[group] = _GROUP_SECONDS.get(group, 0.0) + report.duration


def pytest_terminal_summary(terminalreporter) -> None:
    if not _GROUP_SECONDS:
        return
    total = sum(_GROUP_SECONDS.values())
    terminalreporter.section('time per test module')
    for group, seconds in sorted(_GROUP_SECONDS.items(), key=lambda kv: -kv[1]):
        terminalreporter.write_line(f'{seconds:8.1f} s  {100 * seconds / total:5.1f} %  {group}')
    terminalreporter.write_line(f'{total:8.1f} s  total in tests')
