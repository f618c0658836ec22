"""What every terrain_som node shares: parameters, counters, throttled warnings, health.

A node never dies on a message: callbacks are wrapped by :meth:`TerrainSomNode.guarded`,
which counts and logs (throttled) any exception raised while handling one message.
Every node publishes its status and counters on /diagnostics at about 1 Hz.
"""

from __future__ import annotations

import functools
import time
from collections import Counter
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from terrain_som.ros import topics
from terrain_som.ros.bus import BusPublisher, LocalBus
from terrain_som.ros.params import declare_parameters

#: Seconds between two log lines of the same kind (warnings about bad input).
THROTTLE_S = 5.0


class TerrainSomNode(Node):
    """rclpy Node with declared+validated parameters, counters and /diagnostics."""

    #: Name of the node and of its section in config/terrain_som.yaml.
    NODE_NAME = ''

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        self.bus = bus
        self.params = declare_parameters(self, self.NODE_NAME)
        self.counters: Counter[str] = Counter()
        self.timing: dict[str, list[float]] = {}  # callback -> [n, total s, max s]
        self._last_log: dict[str, float] = {}
        self._last_input: dict[str, float] = {}  # input name -> monotonic time accepted
        self._status = (DiagnosticStatus.OK, 'starting')
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self._rated: list[tuple[str, Any]] = []  # (rate parameter, timer or bus entry)
        self.add_post_set_parameters_callback(self._retime)

    # -- wiring: DDS, or DDS plus the local bus ---------------------------------------
    def subscribe(
        self, msg_type: type, topic: str, callback: Callable, qos, name: str | None = None
    ) -> None:
        """Subscribe a guarded ``callback``, counted as ``name`` (default: its name)."""
        cb = self.guarded(name or callback.__name__.removeprefix('on_'))(callback)
        if self.bus is not None:
            self.bus.subscribe(topic, cb)
        else:
            self.create_subscription(msg_type, topic, cb, qos)

    def publisher(self, msg_type: type, topic: str, qos):
        """Create a publisher (that also feeds the local bus when there is one)."""
        pub = self.create_publisher(msg_type, topic, qos)
        return pub if self.bus is None else BusPublisher(pub, self.bus, topic)

    def periodic(self, period: float, callback: Callable, rate_param: str | None = None) -> None:
        """Call ``callback`` every ``period`` seconds (of bag time under a local bus).

        With ``rate_param`` the period follows ``1 / params[rate_param]`` [Hz] when that
        parameter is changed at run time (validated like every parameter).
        """
        cb = self.guarded(callback.__name__)(callback)
        if self.bus is not None:
            handle = self.bus.add_periodic(period, cb)
        else:
            handle = self.create_timer(period, cb)
        if rate_param is not None:
            self._rated.append((rate_param, handle))

    def _retime(self, changed: list) -> None:
        """Post-set-parameters callback: apply accepted rate changes to their timers."""
        for p in changed:
            for name, handle in self._rated:
                if p.name == name:
                    period = 1.0 / float(p.value)
                    if isinstance(handle, list):  # local bus entry: [period, cb, due]
                        handle[0] = period
                    else:
                        handle.timer_period_ns = int(round(period * 1e9))

    # -- logging and counting -----------------------------------------------------
    def warn_throttled(self, key: str, message: str) -> None:
        """Count ``key`` and log ``message`` at most once per THROTTLE_S per key."""
        self.counters[key] += 1
        now = time.monotonic()
        if now - self._last_log.get(key, -1e9) >= THROTTLE_S:
            self._last_log[key] = now
            n = self.counters[key]
            self.get_logger().warning(f'{message} [{key}: {n} so far]')

    def accept(self, name: str) -> None:
        """Count an input message ``name`` as accepted (``<name>.accepted``) and note its age.

        Every received message ends as exactly one of ``<name>.accepted``, a reason counter
        (``<name>.malformed``, ``<name>.invalid``, ...) or ``<name>.error``; /diagnostics
        reports ``<name>.age_s``, the wall time [s] since the last accepted one.
        """
        self.counters[f'{name}.accepted'] += 1
        self._last_input[name] = time.monotonic()

    def set_status(self, level: int, message: str) -> None:
        """Status reported on /diagnostics (DiagnosticStatus.OK / WARN / ERROR)."""
        self._status = (level, message)

    def guarded(self, name: str) -> Callable:
        """Decorate a callback: time it, count it, and never let an exception escape."""

        def wrap(fn: Callable) -> Callable:
            @functools.wraps(fn)
            def inner(*args, **kwargs):
                self.counters[f'{name}.received'] += 1
                t0 = time.perf_counter()
                try:
                    return fn(*args, **kwargs)
                except Exception as exc:  # noqa: BLE001 - a node never dies on a message
                    self.warn_throttled(
                        f'{name}.error', f'{name}: dropped a message: {type(exc).__name__}: {exc}'
                    )
                    return None
                finally:
                    dt = time.perf_counter() - t0
                    st = self.timing.setdefault(name, [0, 0.0, 0.0])
                    st[0] += 1
                    st[1] += dt
                    st[2] = max(st[2], dt)

            return inner

        return wrap

    def diagnostic_values(self) -> dict[str, Any]:
        """Extra key/values for /diagnostics; nodes override to add their own."""
        return {}

    def _publish_diagnostics(self) -> None:
        level, message = self._status
        values = {k: v for k, v in sorted(self.counters.items())}
        for name, (n, total, worst) in sorted(self.timing.items()):
            values[f'{name}.time_mean_ms'] = f'{1e3 * total / max(n, 1):.3f}'
            values[f'{name}.time_max_ms'] = f'{1e3 * worst:.3f}'
        now = time.monotonic()
        for name, t in sorted(self._last_input.items()):
            values[f'{name}.age_s'] = f'{now - t:.3f}'
        values.update(self.diagnostic_values())
        status = DiagnosticStatus(
            level=level,
            name=f'terrain_som: {self.get_name()}',
            message=message,
            hardware_id='terrain_som',
            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)


def run_node(node_cls: type[TerrainSomNode], args: list[str] | None = None) -> int:
    """Entry point of a node executable: init, spin until Ctrl-C/SIGTERM, clean shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from terrain_som.ros.params import ParameterValidationError

    rclpy.init(args=args)
    node = None
    try:
        try:
            node = node_cls()
        except ParameterValidationError as exc:
            rclpy.logging.get_logger(node_cls.NODE_NAME).error(str(exc))
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
