"""Simulated walks (:mod:`terrain_som.sim`) written as rosbag2 bags of ROS messages.

/camera/points, /imu/data, /odom and /battery_state with the sensor-data QoS, and the
ground-truth sidecar ``ground_truth.json`` beside the bag; ``terrain_som simulate``.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path

from terrain_som.ros import topics


def write_yard_bag(
    out: str | Path,
    seed: int = 0,
    storage: str = 'mcap',
    duration_s: float | None = None,
    progress: bool = False,
    camera=None,
    robot=None,
) -> dict:
    """Generate the yard scenario into the bag ``out``; return a summary dict.

    See :func:`write_scenario_bag` for the summary.
    """
    from terrain_som.sim.scenarios import generate_yard

    return write_scenario_bag(
        out, generate_yard(seed, duration_s, camera, robot), storage, progress
    )


def write_scenario_bag(
    out: str | Path,
    sim,
    storage: str = 'mcap',
    progress: bool = False,
    tap=None,
    namespace: str = '/',
) -> dict:
    """Write the walk ``sim`` (yard, mats, ...) into the bag ``out``; return a summary dict.

    Summary keys: path, size_bytes, messages (per topic), cycles (per terrain),
    pure_cycles (per terrain), duration_s, seconds (wall time).  ``tap(topic, ns, record)``
    sees each record before it is written.  ``namespace``: the topics' (``/hexapod1`` gives
    ``/hexapod1/odom``, as a namespaced robot publishes them).
    """
    from terrain_som.ros.bag import BagWriter, canonical_cdr
    from terrain_som.ros.sim_messages import CDR_ENCODERS, to_message
    from terrain_som.sim.scenarios import write_ground_truth

    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sim.cycles), unit='cycle', desc=sim.scenario, file=sys.stderr)
        sim.on_cycle = lambda _k: bar.update(1)
    from rclpy.serialization import serialize_message

    msgtypes, names = {}, {}
    # payloads canonical here: IMU and odometry packed directly, the rest round-tripped
    with BagWriter(out, storage, canonical=False) as bag:
        for name in (topics.CAMERA_POINTS, topics.IMU, topics.ODOM, topics.BATTERY):
            msgtypes[topics.absolute(name)] = topics.TYPES[name]
            names[topics.absolute(name)] = topics.absolute(name, namespace)
            bag.add_topic(names[topics.absolute(name)], topics.TYPES[name], qos='sensor')
        for topic, ns, rec in sim:
            if tap is not None:
                tap(topic, ns, rec)
            encode = CDR_ENCODERS.get(type(rec))
            if encode is not None:
                data = encode(rec)
            else:
                data = canonical_cdr(msgtypes[topic], serialize_message(to_message(rec)))
            bag.write(names[topic], data, ns)
        counts = dict(bag.counts)
    if bar is not None:
        bar.close()
    truth = sim.ground_truth()
    truth['topics'] = {k: names.get(v, v) for k, v in truth['topics'].items()}
    write_ground_truth(out, truth)
    size = sum(f.stat().st_size for f in Path(out).rglob('*') if f.is_file())
    return {
        'path': str(out),
        'size_bytes': size,
        'messages': counts,
        'cycles': dict(Counter(c.terrain for c in sim.cycles)),
        'pure_cycles': dict(
            Counter(c.terrain for c in sim.cycles if max(c.fractions.values()) == 1.0)
        ),
        'duration_s': sim.duration_s,
        'seconds': time.perf_counter() - t0,
    }


def write_fleet_bags(
    out: str | Path,
    seed: int = 0,
    robots: int = 3,
    duration_s: float | None = None,
    storage: str = 'mcap',
    progress: bool = False,
) -> dict[str, dict]:
    """Write one bag per fleet robot, ``out/<robot>``, topics in its namespace.

    The robots walk different parts of the one yard (:mod:`terrain_som.sim.scenarios.fleet`);
    returns {robot: the bag's summary (:func:`write_scenario_bag`)}.
    """
    from terrain_som.sim.scenarios.fleet import generate_fleet

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return {
        sim.robot_name: write_scenario_bag(
            out / sim.robot_name, sim, storage, progress, namespace='/' + sim.robot_name
        )
        for sim in generate_fleet(seed, robots, duration_s)
    }


class YardStream:
    """The yard's records made by a child process and streamed to this one, in bag order.

    The child simulates the yard (on the other core), writes the bag ``out`` when one is
    given, and sends every record, so that the in-process replay need not wait for a
    bag: :meth:`records` yields (topic, ns, record), :meth:`finish` waits for the child
    and returns the bag's summary (None without ``out``).  ``remote``: a node the child
    runs over the records itself (:mod:`terrain_som.ros.replay.split`); its
    :attr:`registration` is known after construction, and the records of its own
    topics come as None once :meth:`start` said which topics this process takes whole.
    docs/design/demo.md.
    """

    BATCH = 2000  # records per message of the pipe

    def __init__(
        self,
        out: str | Path | None,
        seed: int = 0,
        duration_s: float | None = None,
        remote: str | None = None,
        remote_params: dict | None = None,
    ) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context('spawn')  # no fork of a process with threads
        self.queue = ctx.Queue(maxsize=64)
        self.replies = ctx.Queue()
        args = (self.queue, self.replies, None if out is None else str(out), seed, duration_s)
        self.process = ctx.Process(
            target=_stream_child, args=(*args, remote, dict(remote_params or {})), daemon=True
        )
        self.process.start()
        self.waited_s = 0.0  # [s] this process waited for the child's next message
        self.remote = remote
        self._hello: tuple | None = None  # (truth, registration), once the child sent them
        self.summary: dict | None = None
        self._started = self._done = False

    def _handshake(self) -> tuple:
        """Wait for the child's ground truth and its node's registration (once)."""
        if self._hello is None:
            truth = self._get('truth')
            self._hello = (truth, self._get('node') if self.remote else None)
        return self._hello

    @property
    def truth(self) -> dict:
        """The walk's ground truth (as ``ground_truth.json``); waits for the child."""
        return self._handshake()[0]

    @property
    def duration_s(self) -> float:
        """The walk's duration [s]."""
        return float(self.truth['duration_s'])

    @property
    def registration(self):
        """The remote node's :class:`~terrain_som.ros.replay.split.Registration` (or None)."""
        return self._handshake()[1]

    def _next(self) -> tuple[str, object]:
        """Return the child's next (kind, value); raise if it failed or died."""
        import queue

        t0 = time.perf_counter()
        while True:
            try:
                kind, value = self.queue.get(timeout=1.0)
                self.waited_s += time.perf_counter() - t0
            except queue.Empty:
                if not self.process.is_alive():
                    raise RuntimeError(
                        f'the simulator process died (exit code {self.process.exitcode})'
                    ) from None
                continue
            if kind == 'error':
                self.process.join()
                raise RuntimeError(f'the simulator process failed:\n{value}')
            return kind, value

    def _get(self, want: str):
        kind, value = self._next()
        if kind != want:
            raise RuntimeError(f'simulator process: expected {want!r}, got {kind!r}')
        return value

    def start(self, whole: Iterable[str] | None = None) -> None:
        """Let the child stream; ``whole``: the remote node's topics this process takes too.

        None (or no remote node): every record comes whole.
        """
        if not self._started:
            self._started = True
            self.replies.put(None if whole is None else tuple(whole))

    def records(self, on_events: Callable[[list], None] | None = None):
        """Yield (topic, stamp ns, record or None) in bag order until the last one.

        ``on_events(events)`` gets the remote node's outputs of each batch before its
        records are yielded (:class:`terrain_som.ros.replay.split.StandIn.add`).
        """
        self._handshake()
        self.start()  # (no-op once started)
        while True:
            kind, value = self._next()
            if kind == 'done':
                self.summary, self._done = value, True
                return
            batch, events = value
            if events and on_events is not None:
                on_events(events)
            yield from batch

    def finish(self) -> dict | None:
        """Drain what is left, wait for the child; return the bag's summary."""
        if not self._done:
            for _ in self.records():
                pass
        self.process.join()
        if self.process.exitcode != 0:
            raise RuntimeError(f'the simulator process exited with {self.process.exitcode}')
        return self.summary


def _stream_child(
    queue, replies, out: str | None, seed: int, duration_s: float | None, remote, params
) -> None:
    """Child of :class:`YardStream`: truth, the remote node's registration, records, summary."""
    import traceback

    node = context = None
    try:
        from terrain_som.ros.sim_messages import to_message
        from terrain_som.sim.scenarios import generate_yard

        sim = generate_yard(seed, duration_s)
        queue.put(('truth', sim.ground_truth()))
        if remote:
            node, context, bus = _remote_node(remote, params)
            registration = bus.registration()
            queue.put(('node', registration))
            inputs = set(registration.inputs)
        whole = replies.get()  # None: every record whole
        batch: list = []
        position = 0

        def tap(topic: str, ns: int, rec) -> None:
            nonlocal position
            if node is not None:
                mine = topic in inputs
                bus.feed(position, topic, to_message(rec) if mine else None, ns * 1e-9)
                if mine and whole is not None and topic not in whole:
                    rec = None  # nobody else takes it: the position is enough
            batch.append((topic, ns, rec))
            position += 1
            if len(batch) >= YardStream.BATCH:
                queue.put(('records', (batch.copy(), bus.take() if node else [])))
                batch.clear()

        if out is None:
            summary = None
            for topic, ns, rec in sim:
                tap(topic, ns, rec)
        else:
            summary = write_scenario_bag(out, sim, tap=tap)
        if node is not None:
            bus.finish(position)
        queue.put(('records', (batch, bus.take() if node else [])))
        queue.put(('done', summary))
    except BaseException:  # noqa: BLE001 - the parent reports it
        queue.put(('error', traceback.format_exc()))
        raise
    finally:
        if node is not None:
            import rclpy

            from terrain_som.ros.compose import destroy_nodes

            destroy_nodes([node])
            rclpy.shutdown(context=context)


def _remote_node(name: str, params: dict):
    """Return (node ``name`` on a LoggingBus, its rclpy context, the bus), active."""
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros.compose import node_classes
    from terrain_som.ros.replay.split import LoggingBus

    context = rclpy.Context()
    rclpy.init(context=context, args=['terrain_som_demo_child'])
    bus = LoggingBus()
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    node = node_classes()[name](bus=bus, context=context, parameter_overrides=overrides)
    return node, context, bus
