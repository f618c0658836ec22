"""A fast DDS replay of the demo yard into ``terrain_som run`` under ``use_sim_time``.

``terrain_som bench replay [--rate 15] [--duration S] [--clock-hz HZ]``: gait cycles
against the in-process replay, the last path's start against the robot's last pose [m],
wall time and CPU per process. Specification: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from terrain_som.ros import topics
from terrain_som.ros.compose import NODE_NAMES

#: [s] after the replay, the outputs count as settled when nothing new came for this long.
SETTLE_S = 10.0
#: [s] upper bound on the wait for the outputs to settle.
SETTLE_MAX_S = 180.0
REPO = Path(__file__).resolve().parents[3]


def _cpu_s(pid: int) -> float:
    """CPU time [s] (user + system) of the running process ``pid`` (/proc/PID/stat)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _terrain_som(*args: str) -> list[str]:
    return [sys.executable, '-m', 'terrain_som', *args]


def last_odometry(bag: Path) -> tuple[float, float, float]:
    """(x, y [m], bag time [s]) of the bag's last /odom message: the robot's last pose."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    from terrain_som.ros.bag import iter_bag

    odom = topics.absolute(topics.ODOM)
    last = None
    for m in iter_bag(str(bag)):
        if m.topic == odom:
            last = m
    msg = deserialize_message(bytes(last.rawdata), Odometry)
    p = msg.pose.pose.position
    return float(p.x), float(p.y), last.stamp_ns * 1e-9


def reference_cycles(bag: Path, work: Path) -> dict:
    """Run the in-process replay (``--into-graph``) of ``bag``: gait cycles, wall time [s]."""
    from terrain_som.ros.bag import iter_bag

    out = work / 'reference_outputs'
    t0 = time.perf_counter()
    res = subprocess.run(
        _terrain_som(
            'replay',
            str(bag),
            '--into-graph',
            '--record',
            str(out),
            '--ros-args',
            '-p',
            f'learner_node:state_dir:={work / "state_reference"}',
        ),
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise RuntimeError(f'in-process reference replay failed: {res.stderr[-2000:]}')
    gait, costmap = topics.absolute(topics.GAIT_COSTS), topics.absolute(topics.COSTMAP)
    cycles, last_costmap = 0, None
    for m in iter_bag(str(out)):
        cycles += m.topic == gait
        last_costmap = m if m.topic == costmap else last_costmap
    known = None
    if last_costmap is not None:
        from nav_msgs.msg import OccupancyGrid
        from rclpy.serialization import deserialize_message

        grid = deserialize_message(bytes(last_costmap.rawdata), OccupancyGrid)
        known = costmap_cells(grid)[0]
    return {'cycles': cycles, 'wall_s': wall, 'known_cells': known}


def costmap_cells(grid, xy: tuple[float, float] | None = None) -> tuple[int, bool]:
    """(known cells, whether the cell at map point ``xy`` [m] is known) of an OccupancyGrid."""
    from terrain_som.core.grid import GridGeometry
    from terrain_som.ros.conversions import grid_info, occupancy_grid_to_array

    values, info = occupancy_grid_to_array(grid), grid_info(grid)
    known = int((values >= 0).sum())
    if xy is None:
        return known, False
    cell = GridGeometry(info.resolution, (info.origin_x, info.origin_y), values.shape).cell(*xy)
    return known, cell is not None and bool(values[cell] >= 0)


class Probe:
    """A node of the harness: counts gait costs, keeps the last path and diagnostics."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, Vector3Stamped
        from nav_msgs.msg import OccupancyGrid
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock

        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=['terrain_som_bench_replay'])
        self.node = rclpy.create_node('terrain_som_bench_replay', context=self.context)
        self.lock = threading.Lock()
        self.cycles = 0
        self.last_cycle_wall = math.nan
        self.paths = 0
        self.path = None
        self.last_path_wall = math.nan
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.costmap = None  # the last nav_msgs/OccupancyGrid
        self.node.create_subscription(
            OccupancyGrid, topics.COSTMAP, self._on_costmap, topics.latched_qos()
        )
        self.node.create_subscription(
            Vector3Stamped, topics.GAIT_COSTS, self._on_cycle, topics.stream_qos('reliable')
        )
        self.node.create_subscription(PathMsg, topics.PATH, self._on_path, topics.latched_qos())
        self.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, topics.reliable_qos(100)
        )
        self.goal_pub = self.node.create_publisher(PoseStamped, topics.GOAL, topics.reliable_qos())
        self.clock_pub = self.node.create_publisher(Clock, topics.CLOCK, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _on_cycle(self, msg) -> None:
        with self.lock:
            self.cycles += 1
            self.last_cycle_wall = time.monotonic()

    def _on_path(self, msg) -> None:
        with self.lock:
            self.paths += 1
            self.path = msg
            self.last_path_wall = time.monotonic()

    def _on_costmap(self, msg) -> None:
        with self.lock:
            self.costmap = msg

    def _on_diagnostics(self, msg) -> None:
        with self.lock:
            for st in msg.status:
                name = st.name.split(': ', 1)[-1]
                self.diagnostics[name] = {kv.key: kv.value for kv in st.values}

    def send_goal(self, xy: tuple[float, float], frame: str, timeout: float = 60.0) -> None:
        """Publish the goal once the planner subscribes (twice, 0.5 s apart)."""
        from geometry_msgs.msg import PoseStamped

        end = time.monotonic() + timeout
        while self.goal_pub.get_subscription_count() < 1:
            if time.monotonic() > end:
                raise RuntimeError(f'no planner subscribed {topics.GOAL} within {timeout:.0f} s')
            time.sleep(0.1)
        goal = PoseStamped()
        goal.header.frame_id = frame
        goal.pose.position.x, goal.pose.position.y = map(float, xy)
        goal.pose.orientation.w = 1.0
        for _ in range(2):
            self.goal_pub.publish(goal)
            time.sleep(0.5)

    def nudge_clock(self, t_end: float, steps: int = 3) -> None:
        """/clock past the bag's end, 1 s of sim time a step, so sim-time timers fire."""
        with self.lock:
            self.diagnostics.clear()
        for k in range(1, steps + 1):
            self.clock_step(t_end + 1.01 * k)
            time.sleep(0.5)

    def clock_step(self, t: float) -> None:
        """Publish /clock at ``t`` [s of sim time] (keeps the diagnostics already seen)."""
        from rosgraph_msgs.msg import Clock

        from terrain_som.ros.conversions import seconds_to_stamp

        self.clock_pub.publish(Clock(clock=seconds_to_stamp(t)))

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def measure(
    bag: Path,
    rate: float,
    clock_hz: float | None = None,
    reference: int | None = None,
    work: Path | None = None,
    run_args: tuple[str, ...] = (),
) -> dict:
    """Replay ``bag`` over DDS at ``rate`` into ``terrain_som run`` (use_sim_time); figures.

    ``reference``: the in-process replay's gait cycles (None: run it first);
    ``clock_hz``: ``terrain_som replay --clock-hz`` (None: the replay's default);
    ``run_args``: more ``--ros-args`` items for ``terrain_som run``.  Keys: see :func:`table`.
    """
    from terrain_som.ros.params import load_defaults

    own_tmp = None
    if work is None:
        own_tmp = tempfile.TemporaryDirectory(prefix='terrain_som_bench_replay_')
        work = Path(own_tmp.name)
    out: dict = {'bag': str(bag), 'rate': rate, 'clock_hz': clock_hz}
    if reference is None:
        ref = reference_cycles(bag, work)
        out['reference_cycles'], out['reference_wall_s'] = ref['cycles'], ref['wall_s']
        out['reference_known_cells'] = ref['known_cells']
    else:
        out['reference_cycles'] = reference
    truth = json.loads((bag / 'ground_truth.json').read_text())
    odom_x, odom_y, t_end = last_odometry(bag)
    out['robot_last_xy'] = (odom_x, odom_y)
    # the run's log goes to a file: a pipe nobody reads fills (64 KiB) and then blocks the
    # nodes' logging calls, and with them the executor: the replay stalls, counters vanish
    run_log = open(work / 'run.stderr', 'w+')
    run = subprocess.Popen(
        _terrain_som(
            'run',
            '--ros-args',
            '-p',
            'use_sim_time:=true',
            '-p',
            f'learner_node:state_dir:={work / "state_dds"}',
            *run_args,
        ),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=run_log,
        text=True,
    )
    probe = None
    try:
        probe = Probe()
        probe.send_goal(truth['demo']['goal'], load_defaults('planner_node')['map_frame'])
        clock = ['--clock-hz', f'{clock_hz:g}'] if clock_hz is not None else []
        cpu_run0 = _cpu_s(run.pid)
        cpu_probe0 = time.process_time()
        t0 = time.monotonic()
        logs = [open(work / f'replay.{k}', 'w+') for k in ('stdout', 'stderr')]
        replay = subprocess.Popen(
            _terrain_som('replay', str(bag), '--rate', f'{rate:g}', *clock),
            cwd=REPO,
            stdout=logs[0],
            stderr=logs[1],
            text=True,
        )
        _, status, usage = os.wait4(replay.pid, 0)  # wait4: the child's own CPU time
        t_replay = time.monotonic()
        replay.returncode = os.waitstatus_to_exitcode(status)
        out['replay_status'] = replay.returncode
        for log, key in zip(logs, ('replay_stdout', 'replay_stderr')):
            log.seek(0)
            out[key] = log.read().strip()[-2000:]
            log.close()
        out['replay_wall_s'] = t_replay - t0
        out['cpu_replay'] = (usage.ru_utime + usage.ru_stime) / out['replay_wall_s']
        # the nodes may still work through what DDS queued for them
        end = t_replay + SETTLE_MAX_S
        while time.monotonic() < end and run.poll() is None:
            with probe.lock:
                last = max(
                    (t for t in (probe.last_cycle_wall, probe.last_path_wall, t_replay) if t == t),
                )
                done = probe.cycles >= out['reference_cycles']
            if (done and time.monotonic() - last > 2.0) or time.monotonic() - last > SETTLE_S:
                break
            time.sleep(0.2)
        t_settled = time.monotonic()
        with probe.lock:
            out['cycles'] = probe.cycles
            out['cycles_after_replay_s'] = max(probe.last_cycle_wall - t_replay, 0.0)
            out['paths'] = probe.paths
            path = probe.path
        out['cpu_run'] = (_cpu_s(run.pid) - cpu_run0) / (t_settled - t0)
        out['cpu_bench'] = (time.process_time() - cpu_probe0) / (t_settled - t0)
        if path is not None and path.poses:
            p = path.poses[0].pose.position
            out['path_start_xy'] = (p.x, p.y)
            out['path_start_error_m'] = math.hypot(p.x - odom_x, p.y - odom_y)
            st = path.header.stamp
            out['path_stamp_behind_s'] = t_end - (st.sec + st.nanosec * 1e-9)
        probe.nudge_clock(t_end)
        wait_end = time.monotonic() + 90.0  # a backlog may still be worked through
        step = 3
        while time.monotonic() < wait_end:
            with probe.lock:
                diagnosed = set(NODE_NAMES) <= set(probe.diagnostics)  # every node's last word
                planned = path is not None or probe.path is not None  # a path, if none yet
            if diagnosed and planned:
                break
            # /clock on, 1 s of sim time a step: a lost best-effort step, or a timer that
            # a single jump did not wake, must not leave the final counters unread
            step += 1
            probe.clock_step(t_end + 1.01 * step)
            time.sleep(0.5)
        time.sleep(0.5)
        with probe.lock:
            diag = dict(probe.diagnostics)
            after = probe.path
        if after is not None and after.poses and after is not path:
            p = after.poses[0].pose.position
            out['path_after_nudge_error_m'] = math.hypot(p.x - odom_x, p.y - odom_y)
        prop, learner = diag.get('proprioception_node', {}), diag.get('learner_node', {})
        out['cycles_counter'] = int(prop.get('gait_costs.published', -1))
        out['learner_received'] = int(learner.get('gait_costs.received', -1))
        for key in ('odom', 'imu', 'battery'):
            out[f'proprio_{key}'] = int(prop.get(f'{key}.received', -1))
        planner = diag.get('planner_node', {})
        out['planner_odom'] = int(planner.get('odom.received', -1))
        out['planner_odom_ms'] = float(planner.get('odom.time_mean_ms', 'nan'))
        out['paths_published'] = int(planner.get('path.published', -1))
        costmap = diag.get('costmap_node', {})
        out['costmap_odom'] = int(costmap.get('odom.received', -1))
        out['costmaps_published'] = int(costmap.get('costmap.published', -1))
        out['models_published'] = int(learner.get('model.published', -1))
        out['descriptors_stored'] = int(learner.get('descriptors.stored', -1))
        feature = diag.get('feature_node', {})
        for key in ('received', 'integrated', 'superseded', 'unplaced'):
            out[f'clouds_{key}'] = int(feature.get(f'cloud.{key}', -1))
        with probe.lock:
            grid = probe.costmap
        if grid is not None:
            out['known_cells'], out['goal_known'] = costmap_cells(grid, truth['demo']['goal'])
    finally:
        if probe is not None:
            probe.close()
        if run.poll() is None:
            run.terminate()
            try:
                run.wait(30)
            except subprocess.TimeoutExpired:
                run.kill()
                run.wait()
        run_log.seek(0)
        out['run_stderr'] = run_log.read().strip()[-2000:]
        run_log.close()
        if own_tmp is not None:
            own_tmp.cleanup()
    return out


def table(r: dict) -> str:
    """Format the figures of :func:`measure` as a markdown table."""

    def f(key: str, fmt: str = '{}') -> str:
        v = r.get(key)
        return 'n/a' if v is None else fmt.format(v)

    rows = [
        ('bag', f('bag')),
        (
            'rate, /clock',
            f'{r["rate"]:g}x, '
            + ('default' if r['clock_hz'] is None else f'{r["clock_hz"]:g} Hz'),
        ),
        (
            'gait cycles (probe / proprioception counter / reference)',
            f'{f("cycles")} / {f("cycles_counter")} / {f("reference_cycles")}',
        ),
        ('gait costs the learner received', f('learner_received')),
        ('last cycle after the replay ended [s]', f('cycles_after_replay_s', '{:.1f}')),
        ('paths received', f('paths')),
        ('last path starts at (x, y) [m]', f('path_start_xy', '({0[0]:.2f}, {0[1]:.2f})')),
        ('robot last odometry (x, y) [m]', f('robot_last_xy', '({0[0]:.2f}, {0[1]:.2f})')),
        ('path start to robot [m]', f('path_start_error_m', '{:.2f}')),
        (
            'path after the /clock nudge: start to robot [m]',
            f('path_after_nudge_error_m', '{:.2f}'),
        ),
        ('last path stamp before the bag end [s]', f('path_stamp_behind_s', '{:.1f}')),
        (
            'clouds received / integrated / superseded / unplaced',
            ' / '.join(
                f(f'clouds_{k}') for k in ('received', 'integrated', 'superseded', 'unplaced')
            ),
        ),
        ('descriptors the learner stored', f('descriptors_stored')),
        (
            'costmap known cells (reference), goal known',
            f'{f("known_cells")} ({f("reference_known_cells")}), {f("goal_known")}',
        ),
        (
            'proprioception took odom / imu / battery',
            f'{f("proprio_odom")} / {f("proprio_imu")} / {f("proprio_battery")}',
        ),
        (
            'planner / costmap took odom (planner: mean ms per message)',
            f'{f("planner_odom")} / {f("costmap_odom")} ({f("planner_odom_ms", "{:.2f}")})',
        ),
        (
            'replay wall time [s] (exit status)',
            f'{f("replay_wall_s", "{:.1f}")} ({f("replay_status")})',
        ),
        (
            'CPU run / replay / bench [cores]',
            f'{f("cpu_run", "{:.2f}")} / {f("cpu_replay", "{:.2f}")} / {f("cpu_bench", "{:.2f}")}',
        ),
    ]
    if 'reference_wall_s' in r:
        rows.append(('in-process reference wall time [s]', f('reference_wall_s', '{:.1f}')))
    return '\n'.join(['| figure | value |', '|---|---|', *(f'| {k} | {v} |' for k, v in rows)])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='terrain_som bench replay', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--rate', type=float, default=15.0, help='replay time scale (default 15)')
    parser.add_argument(
        '--clock-hz', type=float, help="terrain_som replay --clock-hz (default: the replay's)"
    )
    parser.add_argument(
        '--duration', type=float, help='cut the yard route [s] (default: the demo yard)'
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--data', default='data', help='cache of generated bags')
    parser.add_argument('--bag', help='replay this simulator bag (with its ground_truth.json)')
    parser.add_argument('--reference', type=int, help='the in-process gait cycles, if known')
    parser.add_argument(
        '--runs', type=int, default=1, help='DDS replays (the reference runs once)'
    )
    parser.add_argument('--json', action='store_true', help='print the figures as JSON too')
    args = parser.parse_args(argv)
    from terrain_som.apps.demo import yard_bag

    bag = Path(args.bag) if args.bag else yard_bag(Path(args.data), args.seed, args.duration)
    reference = args.reference
    for i in range(args.runs):
        r = measure(bag, args.rate, args.clock_hz, reference)
        reference = r['reference_cycles']
        print(f'\nrun {i + 1} of {args.runs}\n' + table(r), flush=True)
        if r.get('replay_status'):
            print(f'replay exit {r["replay_status"]}: {r["replay_stderr"]}')
        if args.json:
            print(json.dumps({k: v for k, v in r.items() if not k.endswith('_stderr')}))
    return 0
