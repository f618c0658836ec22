"""Test helper: ``python -m terrain_som run`` as a child process, stopped and waited for.

Every process started here is killed at the end of its test if it is still running (the
autouse fixture in conftest.py calls :func:`kill_leftovers`), so a failed test never
leaves its graph running into the next test's ROS graph.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
_RUNNING: list[subprocess.Popen] = []


def start_run(*args: str, state_dir: Path | None = None, command: str = 'run') -> subprocess.Popen:
    """Start ``terrain_som <command> *args`` (run: the learner's state in ``state_dir``)."""
    ros = ['--ros-args', '-p', f'learner_node:state_dir:={state_dir}'] if state_dir else []
    if ros and '--ros-args' in args:
        ros = ros[1:]  # add the parameter to the caller's --ros-args
    # files, not pipes: a pipe nobody reads fills (64 KiB) and blocks the nodes' logging
    logs = (tempfile.TemporaryFile('w+'), tempfile.TemporaryFile('w+'))
    proc = subprocess.Popen(
        [sys.executable, '-m', 'terrain_som', command, *args, *ros],
        cwd=REPO,
        env=dict(os.environ),
        stdout=logs[0],
        stderr=logs[1],
        text=True,
    )
    proc.logs = logs
    _RUNNING.append(proc)
    return proc


def run_output(proc: subprocess.Popen) -> tuple[str, str]:
    """(stdout, stderr) of a process of :func:`start_run` so far."""
    texts = []
    for log in proc.logs:
        log.flush()
        log.seek(0)
        texts.append(log.read())
    return texts[0], texts[1]


def run_to_exit(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run ``terrain_som run *args`` to its exit (a start that must fail); output as text."""
    return subprocess.run(
        [sys.executable, '-m', 'terrain_som', 'run', *args],
        cwd=REPO,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def stop_run(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 30.0) -> tuple:
    """Send ``sig`` and wait; return (exit code, stdout, stderr); fail if it hangs."""
    proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(
            f'terrain_som run did not stop within {timeout} s: {run_output(proc)[1][-2000:]}'
        )
    out, err = run_output(proc)
    return proc.returncode, out, err


def wait_until(predicate, timeout: float, what: str, proc: subprocess.Popen | None = None):
    """Poll ``predicate`` every 0.1 s; fail after ``timeout`` s or when ``proc`` exits."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f'terrain_som run exited: {run_output(proc)[1][-3000:]}')
        time.sleep(0.1)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


def kill_leftovers() -> None:
    """Kill the processes started by this test that still run."""
    while _RUNNING:
        proc = _RUNNING.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
