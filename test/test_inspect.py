"""Tests of ``terrain_som inspect`` against a running ``terrain_som run``, and its summaries."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from terrain_som.ros import topics
from terrain_som.ros.compose import NODE_NAMES
from terrain_som.ros.graph_report import summarise_costmap, summarise_model

REPO = Path(__file__).resolve().parents[1]


def test_summaries() -> None:
    values = np.full((3, 4), -1, dtype=np.int8)
    values[0, :2] = (0, 100)
    values[1, 0] = 37
    info = {'resolution': 0.1, 'origin_x': -2.0, 'origin_y': 1.5}
    assert summarise_costmap(values, info) == (
        '4 x 3 cells at 0.100 m, origin (-2.00, 1.50) m, 25.0 % known, values 0..100'
    )
    assert 'values none' in summarise_costmap(np.full((2, 2), -1), info)
    protos = np.zeros((2, 3, 8))
    protos[..., 5] = np.arange(6).reshape(2, 3) + 9.5
    assert summarise_model(protos) == '2 x 3 lattice, dim 8, prototype c1 9.50..14.50 W'


def graph_rows(text: str) -> dict[str, list[str]]:
    """Return the topic rows of ``terrain_som inspect``: topic -> [type, pubs, subs, ...]."""
    rows = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 5 and parts[0].startswith('/'):
            rows[parts[0]] = parts[1:]
    return rows


@pytest.mark.ros
def test_inspect_lists_the_running_graph(tmp_path) -> None:
    env = dict(os.environ)
    run = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'terrain_som',
            'run',
            '--ros-args',
            '-p',
            f'learner_node:state_dir:={tmp_path / "state"}',
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    # the nodes subscribe to driver topics once a publisher appears: play the drivers
    import rclpy

    from terrain_som.ros.bag import message_class

    context = rclpy.Context()
    rclpy.init(context=context)
    drivers = rclpy.create_node('drivers', context=context)
    for t in topics.INPUT_TOPICS:
        drivers.create_publisher(message_class(topics.TYPES[t]), t, topics.reliable_qos())
    try:
        # imports, node start and discovery take a few seconds on a loaded machine, and the
        # nodes subscribe an input only once they see its publisher: ask again (at most 8
        # times) until every node's topics and the odometry readers are in the graph
        for _ in range(8):
            time.sleep(3.0)
            assert run.poll() is None, run.stderr.read()[-2000:]
            t0 = time.perf_counter()
            res = subprocess.run(
                [sys.executable, '-m', 'terrain_som', 'inspect', '--duration', '2'],
                cwd=REPO,
                env=env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            print(f'\n[inspect] --duration 2 took {time.perf_counter() - t0:.1f} s')
            rows = graph_rows(res.stdout)
            odom = rows.get(topics.absolute(topics.ODOM), ['', '', '0'])
            if odom[2] != '0' and all(
                topics.absolute(t) in rows for t in (*topics.INPUT_TOPICS, *topics.OUTPUT_TOPICS)
            ):
                break
    finally:
        run.send_signal(signal.SIGTERM)
        run.communicate(timeout=15)
        drivers.destroy_node()
        rclpy.shutdown(context=context)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = graph_rows(res.stdout)
    for t in map(topics.absolute, (*topics.INPUT_TOPICS, *topics.OUTPUT_TOPICS)):
        assert t in rows, (t, res.stdout)
        assert rows[t][0] == topics.TYPES[t]
    assert topics.DIAGNOSTICS in rows
    assert rows[topics.absolute(topics.GAIT_COSTS)][1] == '1'  # one publisher
    # five nodes take odometry through two shared readers (terrain_som/ros/shared_input.py):
    # every sample (feature, proprioception, learner) and the newest (costmap, planner)
    assert rows[topics.absolute(topics.ODOM)][2] == '2'
    assert float(rows[topics.DIAGNOSTICS][3]) > 1.0  # 5 nodes at ~1 Hz each
    nodes = re.search(r'^nodes: (.*)$', res.stdout, re.M)[1].split(', ')
    assert set(NODE_NAMES) <= set(nodes)
    for n in NODE_NAMES:
        assert f'terrain_som: {n} [' in res.stdout
