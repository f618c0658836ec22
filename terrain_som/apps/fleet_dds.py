"""``terrain_som demo --fleet N --over-dds``: each robot in its own process, linked over DDS.

What runs on a robot's computer runs in one process per robot: its five nodes in its
namespace on a LocalBus, replaying its bag in bag order (:func:`run_robot`). What crosses
between computers crosses over DDS only: the learner's ``<ns>/terrain_som/samples`` go
out, ``<ns>/terrain_som/samples_since`` and the fleet's ``/fleet/terrain_som/model`` and
``model_info`` come in (the bus's ``external`` topics), and the fleet learner is
``terrain_som fleet`` in a process of its own. :func:`run_fleet_over_dds` starts them,
waits until the fleet holds every sample every robot stored, then has each robot score
its costmap under its own model and under the fleet's last one (received over DDS), as
``demo --fleet`` does in one process. Bytes are counted where they are sent (samples)
and where they arrive (the fleet's model). docs/design/fleet.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.apps.fleet_demo import (
    FleetResult,
    RobotScore,
    fleet_figure,
    resent_counts,
    robot_suite,
    score,
    walked_terrains,
)
from terrain_som.ros import topics as contract

#: Seconds to wait for a robot's walk, and for the fleet to catch up after the last one.
WALK_TIMEOUT_S = 1800.0
CATCH_UP_TIMEOUT_S = 300.0


def external_topics(robot: str) -> list[str]:
    """Return the topics robot ``robot`` (no leading /) takes over DDS from the fleet."""
    fleet_model = contract.absolute(contract.MODEL, contract.FLEET_NAMESPACE)
    return [
        contract.absolute(contract.SAMPLES_SINCE, '/' + robot),
        fleet_model,
        fleet_model + '_info',
    ]


def _say(**line: Any) -> None:
    """One JSON line to the orchestrator (stdout is the protocol, logs go to stderr)."""
    sys.stdout.write(json.dumps(line) + '\n')
    sys.stdout.flush()


class _FleetWatch:
    """The fleet's model and model_info as they arrive over DDS; bytes counted."""

    def __init__(self, node) -> None:
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Float32MultiArray, String

        self.lock = threading.Lock()
        self.model = self.info_msg = None
        self.info: dict = {}
        self.bytes = {'model': 0, 'model_info': 0}
        self._size = serialize_message
        topic = contract.absolute(contract.MODEL, contract.FLEET_NAMESPACE)
        qos = contract.latched_qos()
        node.create_subscription(Float32MultiArray, topic, self._on_model, qos)
        node.create_subscription(String, topic + '_info', self._on_info, qos)

    def _on_model(self, msg) -> None:
        with self.lock:
            self.model = msg
            self.bytes['model'] += len(self._size(msg))

    def _on_info(self, msg) -> None:
        with self.lock:
            self.info_msg, self.info = msg, json.loads(msg.data)
            self.bytes['model_info'] += len(self._size(msg))

    def final(self, expect: dict[str, int], settings) -> bool:
        """Tell whether the fleet's last model is its model of every expected sample."""
        from terrain_som.core.learning.schedule import last_refit_point

        with self.lock:
            info = self.info
            total = sum(expect.values())
            point = last_refit_point(total, settings.min_samples, settings.retrain_every)
            return (
                self.model is not None
                and info.get('fleet') == expect
                and info.get('samples') == total
                and info.get('refit_point') == point
            )


def run_robot(
    robot: str, bag: Path, out: Path, seed: int = 0, descriptor: str | None = None
) -> int:
    """One robot's process: its suite on a LocalBus, the fleet link over DDS (see module).

    Says ``{"done": samples}`` on stdout after its walk, reads ``{"expect": {ns: n}}`` on
    stdin, waits for the fleet's model of those samples, scores, writes
    ``out/<robot>/result.json`` and ``grids.npz`` and says ``{"result": path}``.
    """
    import rclpy
    from rclpy.serialization import serialize_message

    from terrain_som.core.som.settings import SomSettings
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes, executor_for, spin
    from terrain_som.ros.params import default_descriptor, load_defaults
    from terrain_som.ros.replay.in_process import replay_bags_into_graph

    descriptor = descriptor or default_descriptor()
    ns = '/' + robot
    truth = json.loads((bag / 'ground_truth.json').read_text())
    mine = out / robot
    mine.mkdir(parents=True, exist_ok=True)
    context = rclpy.Context()
    rclpy.init(context=context, args=[f'terrain_som_fleet_{robot}'])
    bus = LocalBus(external=external_topics(robot))
    nodes: dict[str, Any] = {}
    probe = None
    fleet_model = contract.absolute(contract.MODEL, contract.FLEET_NAMESPACE)
    stop = threading.Event()
    spinner = None
    try:
        nodes = robot_suite(robot, bus, context, mine / 'state', seed, descriptor, fleet_model)
        probe = rclpy.create_node(f'fleet_watch_{robot}', context=context, namespace=ns)
        watch = _FleetWatch(probe)
        own: dict[str, Any] = {}
        sent = {'samples': 0}
        own_model = contract.absolute(contract.MODEL, ns)
        bus.subscribe(own_model, lambda m: own.__setitem__('model', m))
        bus.subscribe(own_model + '_info', lambda m: own.__setitem__('info', m))

        def count_sent(msg) -> None:
            sent['samples'] += len(serialize_message(msg))

        bus.subscribe(contract.absolute(contract.SAMPLES, ns), count_sent)
        executor = executor_for(1, context=context)
        for n in [*nodes.values(), probe]:
            executor.add_node(n)
        spinner = threading.Thread(target=spin, args=(executor, context, stop), daemon=True)
        spinner.start()
        stats = replay_bags_into_graph([bag], bus)
        learner = nodes['learner_node']
        learner.learner.wait_for_refit()
        learner.publish_model()  # the final model, refits included
        _say(robot=robot, done=learner.learner.n_samples, bag_time=stats.bag_time)
        told: queue.Queue = queue.Queue()  # the orchestrator's line, read aside
        threading.Thread(target=lambda: told.put(sys.stdin.readline()), daemon=True).start()
        while told.empty():  # the walk is over; the fleet may still ask (samples_since)
            bus.drain()
            time.sleep(0.05)
        expect = json.loads(told.get())['expect']
        settings = SomSettings.from_mapping(load_defaults('fleet_node'))  # its schedule
        deadline = time.monotonic() + CATCH_UP_TIMEOUT_S
        while not watch.final(expect, settings):  # samples_since answered meanwhile
            bus.drain()
            if time.monotonic() > deadline:
                raise TimeoutError(f'{robot}: no fleet model of {expect}; last {watch.info}')
            time.sleep(0.05)
        bus.drain()
        cn, pp = nodes['costmap_node'], nodes['planner_node'].params
        result: dict[str, Any] = {'robot': robot, 'samples': learner.learner.n_samples}
        grids = {}
        with watch.lock:
            fleet_msgs = (watch.model, watch.info_msg)
        for label, (model, info) in (
            ('own', (own['model'], own['info'])),
            ('fleet', fleet_msgs),
        ):
            cn.on_model(model)
            cn.on_model_info(info)
            cn.update()
            s = score(cn.last_products, truth, pp)
            result[label] = {
                'interior_c1': s.interior_c1,
                'path_cost_true': s.path_cost_true,
                'optimum_cost_true': s.optimum_cost_true,
            }
            grids[label] = cn.last_products.grid.costs[..., 0]
        geo = cn.last_products.geometry
        result['fleet_samples'] = watch.info['samples']
        result['resent'] = resent_counts(learner)
        result['bytes'] = {'samples': sent['samples'], **watch.bytes}
        result['wall_time'] = stats.wall_time
        np.savez(
            mine / 'grids.npz',
            own=grids['own'],
            fleet=grids['fleet'],
            resolution=geo.resolution,
            origin=np.asarray(geo.origin, float),
        )
        path = mine / 'result.json'
        path.write_text(json.dumps(result))
        _say(robot=robot, result=str(path))
        return 0
    finally:
        stop.set()
        if spinner is not None:
            spinner.join(timeout=10.0)
        destroy_nodes(list(nodes.values()) + ([probe] if probe is not None else []))
        rclpy.shutdown(context=context)


class _Lines:
    """A robot process's protocol lines (stdout), read by a thread so that waits can end."""

    def __init__(self, proc: subprocess.Popen, robot: str, log: Path) -> None:
        self.proc, self.robot, self.log = proc, robot, log
        self.queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            try:
                self.queue.put(json.loads(raw))
            except ValueError:
                continue
        self.queue.put(None)  # end of output: the process is gone

    def _tail(self) -> str:
        return self.log.read_text()[-3000:] if self.log.exists() else ''

    def next(self, key: str, timeout: float) -> dict:
        """Return the next line with ``key``; raise, with the log's tail, on exit or timeout."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.queue.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                why = f'did not say {key!r} within {timeout:.0f} s'
                raise RuntimeError(f'{self.robot} {why}:\n{self._tail()}') from None
            if line is None:
                why = f'exited ({self.proc.wait()}) before saying {key!r}'
                raise RuntimeError(f'{self.robot} {why}:\n{self._tail()}')
            if key in line:
                return line


def run_fleet_over_dds(
    out: Path,
    bags: dict[str, Path],
    seed: int = 0,
    progress: bool = True,
    descriptor: str | None = None,
) -> FleetResult:
    """Start the fleet and one process per robot; return what ``demo --fleet`` measures.

    The processes inherit this one's environment (ROS_DOMAIN_ID, the discovery range).
    """
    import shutil

    from terrain_som.ros.params import default_descriptor

    descriptor = descriptor or default_descriptor()
    robots = list(bags)
    out.mkdir(parents=True, exist_ok=True)
    for d in [out / r for r in robots] + [out / 'fleet_state']:
        shutil.rmtree(d, ignore_errors=True)
    env = dict(os.environ)
    fleet_cmd = [sys.executable, '-m', 'terrain_som', 'fleet', '--robots']
    fleet_cmd += ['/' + r for r in robots] + ['--state-dir', str(out / 'fleet_state')]
    fleet_cmd += ['--ros-args', '-p', f'seed:={seed}', '-p', f'descriptor:={descriptor}']
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {r: out / f'{r}.log' for r in ['fleet', *robots]}
    files = {k: open(p, 'w') for k, p in logs.items()}  # noqa: SIM115 (closed below)
    t0 = time.perf_counter()
    try:
        procs['fleet'] = subprocess.Popen(fleet_cmd, env=env, stderr=files['fleet'], text=True)
        for r in robots:
            cmd = [sys.executable, '-m', 'terrain_som.apps.fleet_dds', r, str(bags[r])]
            cmd += [str(out), '--seed', str(seed), '--descriptor', descriptor]
            procs[r] = subprocess.Popen(
                cmd,
                env=env,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=files[r],
                text=True,
            )
        lines = {r: _Lines(procs[r], r, logs[r]) for r in robots}
        done = {}
        for r in robots:
            done[r] = lines[r].next('done', WALK_TIMEOUT_S)
            if progress:
                print(f'{r}: walk replayed, {done[r]["done"]} samples stored', flush=True)
        expect = json.dumps({'expect': {'/' + r: int(done[r]['done']) for r in robots}})
        for r in robots:
            procs[r].stdin.write(expect + '\n')
            procs[r].stdin.flush()
        results = {}
        for r in robots:
            path = lines[r].next('result', CATCH_UP_TIMEOUT_S + 60.0)['result']
            results[r] = json.loads(Path(path).read_text())
            procs[r].wait(timeout=60)
        wall = time.perf_counter() - t0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in files.values():
            f.close()
    return _result(out, bags, robots, done, results, wall)


def _result(out, bags, robots, done, results, wall) -> FleetResult:
    """Gather the robots' results into a FleetResult; draw the figure."""
    from terrain_som.core.grid import GridGeometry

    res = FleetResult(robots)
    truths = {r: json.loads((bags[r] / 'ground_truth.json').read_text()) for r in robots}
    grids = {}
    for r in robots:
        got = results[r]
        res.scores[r] = {}
        for label in ('own', 'fleet'):
            s = RobotScore(
                interior_c1={t: tuple(v) for t, v in got[label]['interior_c1'].items()},
                path_cost_true=_num(got[label]['path_cost_true']),
                optimum_cost_true=_num(got[label]['optimum_cost_true']),
            )
            res.scores[r][label] = s
        res.samples[r] = got['samples']
        res.walked[r] = walked_terrains(truths[r])
        res.durations[r] = float(truths[r]['duration_s'])
        res.traffic[r] = got['bytes']['samples']
        res.resent[r] = tuple(got['resent'])
        g = np.load(out / r / 'grids.npz')
        geo = GridGeometry(float(g['resolution']), tuple(g['origin']), g['own'].shape)
        grids[r] = (geo, g['own'], g['fleet'])
    first = results[robots[0]]['bytes']  # every robot receives the same fleet messages
    res.traffic['model'], res.traffic['model_info'] = first['model'], first['model_info']
    res.samples['fleet'] = results[robots[0]]['fleet_samples']
    res.bag_time = max(float(d['bag_time']) for d in done.values())
    res.wall_time = wall
    res.processes = len(robots) + 1
    fleet_figure(out / 'fleet_costmaps.png', grids, truths, robots)
    return res


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def main(argv: list[str] | None = None) -> int:
    """Run a robot's process of :func:`run_fleet_over_dds` (``python -m`` this module)."""
    p = argparse.ArgumentParser(prog='python -m terrain_som.apps.fleet_dds')
    p.add_argument('robot')
    p.add_argument('bag', type=Path)
    p.add_argument('out', type=Path)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--descriptor')
    a = p.parse_args(argv)
    return run_robot(a.robot, a.bag, a.out, a.seed, a.descriptor)


if __name__ == '__main__':
    sys.exit(main())
