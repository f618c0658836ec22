"""Simulated walks (:mod:`terrain_som.sim`) written as rosbag2 bags of ROS messages.

/camera/points, /imu/data, /odom and /battery_state with the sensor-data QoS, and the
ground-truth sidecar ``ground_truth.json`` beside the bag; ``terrain_som simulate``.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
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
    out: str | Path, sim, storage: str = 'mcap', progress: bool = False, tap=None
) -> dict:
    """Write the walk ``sim`` (yard, mats, ...) into the bag ``out``; return a summary dict.

    Summary keys: path, size_bytes, messages (per topic), cycles (per terrain),
    pure_cycles (per terrain), duration_s, seconds (wall time).  ``tap(topic, ns, record)``
    sees each record before it is written.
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

    msgtypes = {}
    # payloads canonical here: IMU and odometry packed directly, the rest round-tripped
    with BagWriter(out, storage, canonical=False) as bag:
        for name in (topics.CAMERA_POINTS, topics.IMU, topics.ODOM, topics.BATTERY):
            msgtypes[topics.absolute(name)] = topics.TYPES[name]
            bag.add_topic(topics.absolute(name), topics.TYPES[name], qos='sensor')
        for topic, ns, rec in sim:
            if tap is not None:
                tap(topic, ns, rec)
            encode = CDR_ENCODERS.get(type(rec))
            if encode is not None:
                data = encode(rec)
            else:
                data = canonical_cdr(msgtypes[topic], serialize_message(to_message(rec)))
            bag.write(topic, data, ns)
        counts = dict(bag.counts)
    if bar is not None:
        bar.close()
    write_ground_truth(out, sim.ground_truth())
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


class YardStream:
    """The yard bag written by a child process, its records streamed to this one meanwhile.

    The child runs :func:`write_yard_bag` into ``out`` (on the other core) and sends every
    record it writes, in bag order, so that the in-process replay of a bag not yet on
    disk need not wait for it: :meth:`records` yields (topic, ns, record) as the bag has
    them, :meth:`finish` waits for the bag and returns the summary.  docs/design/demo.md.
    """

    BATCH = 2000  # records per message of the pipe

    def __init__(self, out: str | Path, seed: int = 0, duration_s: float | None = None) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context('spawn')  # no fork of a process with threads
        self.queue = ctx.Queue(maxsize=64)
        self.process = ctx.Process(
            target=_stream_child, args=(self.queue, str(out), seed, duration_s), daemon=True
        )
        self.process.start()
        self.truth = self._get('truth')
        self.duration_s = float(self.truth['duration_s'])
        self.summary: dict | None = None

    def _next(self) -> tuple[str, object]:
        """Return the child's next (kind, value); raise if it failed or died."""
        import queue

        while True:
            try:
                kind, value = self.queue.get(timeout=1.0)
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

    def records(self):
        """Yield (topic, stamp ns, record) in bag order until the last one is written."""
        while True:
            kind, value = self._next()
            if kind == 'done':
                self.summary = value
                return
            yield from value

    def finish(self) -> dict:
        """Drain what is left, wait for the child; return the bag's summary."""
        if self.summary is None:
            for _ in self.records():
                pass
        self.process.join()
        if self.process.exitcode != 0:
            raise RuntimeError(f'the simulator process exited with {self.process.exitcode}')
        return self.summary


def _stream_child(queue, out: str, seed: int, duration_s: float | None) -> None:
    """Child of :class:`YardStream`: write the bag, send the truth, the records, the summary."""
    import traceback

    try:
        from terrain_som.sim.scenarios import generate_yard

        sim = generate_yard(seed, duration_s)
        queue.put(('truth', sim.ground_truth()))
        batch: list = []

        def tap(topic: str, ns: int, rec) -> None:
            batch.append((topic, ns, rec))
            if len(batch) >= YardStream.BATCH:
                queue.put(('records', batch.copy()))
                batch.clear()

        summary = write_scenario_bag(out, sim, tap=tap)
        queue.put(('records', batch))
        queue.put(('done', summary))
    except BaseException:  # noqa: BLE001 - the parent reports it
        queue.put(('error', traceback.format_exc()))
        raise
