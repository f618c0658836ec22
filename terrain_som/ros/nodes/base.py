"""What every terrain_som node shares: lifecycle, parameters, QoS, counters, health.

Managed nodes (rclpy.lifecycle): ``configure`` declares and validates the parameters and
runs the node's :meth:`TerrainSomNode.setup` (core objects, publishers, services; the
subscriptions and timers it asks for are recorded); ``activate`` creates the
subscriptions and timers and enables the publishers; ``deactivate`` removes the
subscriptions and timers again (input stops; latched outputs stay available);
``cleanup`` and ``shutdown`` run :meth:`TerrainSomNode.teardown` (the learner saves) and
release everything.  With ``autostart`` (the default) a node configures and activates
itself when it is created; without, it waits for a lifecycle manager.  The standard
services are there: ``<node>/get_state``, ``<node>/change_state``, ...

A node never dies on a message: callbacks are wrapped by :meth:`TerrainSomNode.guarded`,
which counts and logs (throttled) any exception raised while handling one message.

QoS of driver topics (``input_reliability`` / ``cloud_reliability`` ``auto``): like
rosbag2's recorder, the subscription is made once a publisher is seen, reliable when every
publisher offers reliable and best effort (keep last) otherwise; a publisher that appears
later with another QoS makes the node subscribe again (logged).  An incompatible-QoS
event is logged once per topic with both profiles.

Health on /diagnostics (about 1 Hz): the node's status and counters, the age [s] of each
input, WARN naming an input silent for more than :data:`SILENT_PERIODS` of its observed
periods (at least :data:`MIN_SILENCE_S`), STALE when none of the node's inputs has
arrived for :data:`STALE_S`, ERROR when the node reports one (a failed save).  Ages use
the node's clock, so with ``use_sim_time`` they are in bag time.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from terrain_som.ros import topics
from terrain_som.ros.bus import BusPublisher, LocalBus
from terrain_som.ros.params import (
    ParameterValidationError,
    declare_parameters,
    declare_spec,
    load_defaults,
    spec_of,
    unknown_overrides,
)
from terrain_som.ros.shared_input import SHARED_INPUTS

#: Seconds between two log lines of the same kind (warnings about bad input).
THROTTLE_S = 5.0
#: An input is silent after this many of its observed periods ...
SILENT_PERIODS = 5.0
#: ... and at least this long [s] (node clock).
MIN_SILENCE_S = 2.0
#: No input at all for this long [s] (since activation or the last one) is STALE.
STALE_S = 10.0
#: Seconds between two checks of the publishers' QoS of adaptive subscriptions.
QOS_POLL_S = 0.5

OK, WARN, ERROR, STALE = (
    int.from_bytes(v, 'little')
    for v in (
        DiagnosticStatus.OK,
        DiagnosticStatus.WARN,
        DiagnosticStatus.ERROR,
        DiagnosticStatus.STALE,
    )
)
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


@dataclass
class _Subscription:
    msg_type: type
    topic: str
    callback: Callable
    qos: Any  # a QoSProfile or a topics.AdaptiveQos
    name: str
    handle: Any = None  # the rclpy Subscription (DDS) or True (bus)
    reliable: bool | None = None  # adaptive: what the current subscription is
    raw: bool = False  # DDS: the callback gets the serialized CDR bytes
    shared: bool = False  # DDS: one subscription for the process (shared_input)
    shared_key: Any = None  # the shared subscription joined (handle: its rclpy one)


@dataclass
class _Periodic:
    period: float
    callback: Callable
    rate_param: str | None
    handle: Any = None  # rclpy Timer or a LocalBus entry
    steady: bool = False  # DDS: on the steady clock, whatever use_sim_time says


class TerrainSomNode(LifecycleNode):
    """rclpy lifecycle node with validated parameters, managed I/O, counters and health."""

    #: Name of the node and of its section in config/terrain_som.yaml.
    NODE_NAME = ''

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        self.bus = bus
        self.params: dict[str, Any] = {}
        self.counters: Counter[str] = Counter()
        self.timing: dict[str, list[float]] = {}  # callback -> [n, total s, max s]
        self._last_log: dict[str, float] = {}
        self._inputs: dict[str, list[float]] = {}  # name -> [last t, mean period] (node clock)
        self._watched: tuple[str, ...] = ()
        self._active_since: float | None = None
        self._status = (OK, 'unconfigured')
        self._subs: list[_Subscription] = []
        self._periodics: list[_Periodic] = []
        self._own_publishers: list[Any] = []
        self._own_services: list[Any] = []
        self._qos_timer = None
        # held while subscriptions are made or removed: the QoS timer may run in another
        # executor thread while a lifecycle transition removes them
        self._io_lock = threading.RLock()
        self._incompatible_logged: set[str] = set()
        self._configure_error: Exception | None = None
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        autostart = declare_spec(
            self,
            spec_of(self.NODE_NAME, 'autostart'),
            bool(load_defaults(self.NODE_NAME).get('autostart', True)),
        )
        if autostart:
            try:
                self.start()
            except BaseException:
                # A node that cannot start is not left in the graph: without this, its
                # rcl node (and its context's DDS participant) lives on for as long as the
                # exception is referenced, and other processes still see its name.
                self.destroy_node()
                raise

    # -- lifecycle -----------------------------------------------------------------
    def start(self) -> None:
        """Configure and activate now; a configure failure is raised (bad parameters)."""
        if self.trigger_configure() != SUCCESS:
            error = self._configure_error
            if isinstance(error, ParameterValidationError):
                raise error
            what = f'{type(error).__name__}: {error}' if error else 'configure failed'
            raise NodeStartError(f'{self.NODE_NAME} did not start: {what}') from error
        if self.trigger_activate() != SUCCESS:
            raise NodeStartError(f'{self.NODE_NAME} did not start: activate failed')

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active' or 'finalized' (or a transition)."""
        return self._state_machine.current_state[1]

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            if not self.params:
                self.params = declare_parameters(self, self.NODE_NAME, self._on_parameters)
                unknown = unknown_overrides(self, self.NODE_NAME)
                if unknown:
                    self.get_logger().warning(
                        f'unknown parameter(s) for {self.NODE_NAME}, ignored: '
                        f'{", ".join(unknown)} (a typo in the params file?)'
                    )
            self.setup()
        except ParameterValidationError as exc:
            self._configure_error = exc
            self.get_logger().error(str(exc))
            return FAILURE
        except Exception as exc:  # noqa: BLE001 - a failed configure is reported, not raised
            self._configure_error = exc
            self.get_logger().error(f'configure failed: {type(exc).__name__}: {exc}')
            self._release()
            return FAILURE
        self.set_status(OK, 'inactive')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._io_lock:
            for sub in self._subs:
                self._create_subscription(sub)
        for per in self._periodics:
            self._create_periodic(per)
        if self.bus is None and any(isinstance(s.qos, topics.AdaptiveQos) for s in self._subs):
            # steady clock: under use_sim_time the graph must be watched before /clock runs
            from rclpy.clock import Clock, ClockType

            self._qos_timer = self.create_timer(
                QOS_POLL_S, self._adapt_qos, clock=Clock(clock_type=ClockType.STEADY_TIME)
            )
        self._active_since = self._now()
        self.set_status(OK, 'active')
        result = super().on_activate(state)  # enables the lifecycle publishers
        self.activated()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_io()
        self.deactivated()
        self.set_status(OK, 'inactive')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.set_status(OK, 'unconfigured')
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if state.label == 'active':
            self._stop_io()
        if state.label in ('active', 'inactive'):
            self._release()
        self.set_status(OK, 'finalized')
        return super().on_shutdown(state)

    def shutdown(self) -> None:
        """Bring the node to 'finalized' (teardown included) from any primary state.

        After SIGTERM or Ctrl-C the context is already shut down and the state machine can
        no longer announce transitions: the node is then released directly (the learner
        still saves).
        """
        state = self.lifecycle_state
        if state not in ('unconfigured', 'inactive', 'active'):
            return
        if self.context.ok():
            try:
                self.trigger_shutdown()
                return
            except Exception as exc:  # noqa: BLE001 - fall back to a direct release
                self.get_logger().warning(f'lifecycle shutdown failed ({exc}); releasing')
        if state == 'active':
            with contextlib.suppress(Exception):
                self._stop_io()
        if state in ('active', 'inactive'):
            self._release()

    close = shutdown  # what destroy_nodes and the tests call before destroy_node

    def _stop_io(self) -> None:
        with self._io_lock:
            self._stop_io_locked()

    def _stop_io_locked(self) -> None:
        if self._qos_timer is not None:
            self.destroy_timer(self._qos_timer)
            self._qos_timer = None
        for sub in self._subs:
            self._destroy_subscription(sub)
        for per in self._periodics:
            if per.handle is not None:
                if self.bus is not None:
                    self.bus.remove_periodic(per.handle)
                else:
                    self.destroy_timer(per.handle)
                per.handle = None
        self._active_since = None

    def _release(self) -> None:
        try:
            self.teardown()
        finally:
            for pub in self._own_publishers:
                with contextlib.suppress(Exception):  # the context may be gone already
                    self.destroy_lifecycle_publisher(getattr(pub, 'publisher', pub))
            for srv in self._own_services:
                with contextlib.suppress(Exception):
                    self.destroy_service(srv)
            self._own_publishers, self._own_services, self._subs, self._periodics = [], [], [], []
            SHARED_INPUTS.release(self)

    def destroy_node(self) -> None:
        """Destroy the node; a shared subscription it hosts moves to another node first."""
        SHARED_INPUTS.release(self)
        super().destroy_node()

    # -- what a node defines ---------------------------------------------------------
    def setup(self) -> None:
        """Create core objects, publishers and services; ask for subscriptions and timers."""

    def teardown(self) -> None:
        """Release what setup made (the learner saves); called on cleanup and shutdown."""

    def activated(self) -> None:
        """React to becoming active (the subscriptions exist, publishers are enabled)."""

    def deactivated(self) -> None:
        """React to becoming inactive (the subscriptions are gone)."""

    def apply_parameters(self, changed: dict[str, Any]) -> None:
        """Apply run-time parameter changes (``self.params`` is already updated)."""

    def effective(self, name: str) -> Any:
        """Return the value of parameter ``name`` that the node uses now (tests prove it).

        A rate parameter is read back from its running timer; nodes override this for the
        values their core objects hold.
        """
        for per in self._periodics:
            if per.rate_param == name and per.handle is not None:
                if isinstance(per.handle, list):  # local bus entry: [period, cb, due]
                    return 1.0 / per.handle[0]
                return 1e9 / per.handle.timer_period_ns
        return self.params[name]

    def _on_parameters(self, changed: dict[str, Any]) -> None:
        for per in self._periodics:
            if per.rate_param in changed:
                per.period = 1.0 / float(changed[per.rate_param])
                if isinstance(per.handle, list):  # local bus entry: [period, cb, due]
                    per.handle[0] = per.period
                elif per.handle is not None:
                    per.handle.timer_period_ns = int(round(per.period * 1e9))
        self.apply_parameters(changed)

    # -- wiring: DDS, or the local bus -------------------------------------------------
    def subscribe(
        self,
        msg_type: type,
        topic: str,
        callback: Callable,
        qos,
        name: str | None = None,
        raw: bool = False,
        shared: bool = False,
    ) -> None:
        """Ask for a guarded subscription, made on activation (counted as ``name``).

        ``qos`` is a QoSProfile or a :class:`terrain_som.ros.topics.AdaptiveQos`.  With
        ``raw`` a DDS subscription hands the callback the serialized CDR bytes (no
        deserialization); the local bus still hands it message objects.  With ``shared``
        the nodes of the process that take ``topic`` with the same type and QoS share one
        DDS subscription (:mod:`terrain_som.ros.shared_input`).
        """
        name = name or callback.__name__.removeprefix('on_')
        self._subs.append(
            _Subscription(
                msg_type,
                topic,
                self.guarded(name)(callback),
                qos,
                name,
                raw=raw,
                shared=shared and not raw,
            )
        )

    def publisher(self, msg_type: type, topic: str, qos):
        """Create a lifecycle publisher (that also feeds the local bus when there is one)."""
        pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        if self.bus is not None:
            pub = BusPublisher(pub, self.bus, self.resolve_topic_name(topic))
        self._own_publishers.append(pub)
        return pub

    def service(self, srv_type: type, name: str, callback: Callable) -> Any:
        """Create a service (kept until cleanup); ``name`` is relative to the node (``~/``)."""
        srv = self.create_service(srv_type, name, callback)
        self._own_services.append(srv)
        return srv

    def periodic(
        self,
        period: float,
        callback: Callable,
        rate_param: str | None = None,
        steady: bool = False,
    ) -> None:
        """Call ``callback`` every ``period`` s while active (of bag time under a local bus).

        With ``rate_param`` the period follows ``1 / params[rate_param]`` [Hz] when that
        parameter is changed at run time.  Over DDS the period is of the node's clock (bag
        time under ``use_sim_time``), or with ``steady`` of the steady clock: an arrival
        clock (a stream silent for so many seconds) must not run 15 times faster in a 15x
        replay, where a 0.4 s hiccup of one stream was 5.5 s of /clock.
        """
        self._periodics.append(
            _Periodic(period, self.guarded(callback.__name__)(callback), rate_param, steady=steady)
        )

    def _create_periodic(self, per: _Periodic) -> None:
        if self.bus is not None:
            per.handle = self.bus.add_periodic(per.period, per.callback)
        elif per.steady:
            from rclpy.clock import Clock, ClockType

            clock = Clock(clock_type=ClockType.STEADY_TIME)
            per.handle = self.create_timer(per.period, per.callback, clock=clock)
        else:
            per.handle = self.create_timer(per.period, per.callback)

    def _create_subscription(self, sub: _Subscription) -> None:
        if self.bus is not None:
            self.bus.subscribe(self.resolve_topic_name(sub.topic), sub.callback)
            sub.handle = True
            return
        qos = sub.qos
        if isinstance(qos, topics.AdaptiveQos):
            offered = self._offered_reliable(sub.topic)
            if offered is None:
                return  # no publisher yet: subscribe once one appears (_adapt_qos)
            sub.reliable = offered
            qos = qos.reliable if offered else qos.best_effort
        if sub.shared:
            sub.shared_key = SHARED_INPUTS.join(
                self,
                sub.msg_type,
                sub.topic,
                qos,
                sub.callback,
                self._event_callbacks(sub.topic, qos, sub.name),
            )
            sub.handle = SHARED_INPUTS.subscription(sub.shared_key)
            return
        sub.handle = self.create_subscription(
            sub.msg_type,
            sub.topic,
            sub.callback,
            qos,
            event_callbacks=self._event_callbacks(sub.topic, qos, sub.name),
            raw=sub.raw,
        )

    def _destroy_subscription(self, sub: _Subscription) -> None:
        if sub.handle is None:
            return
        if self.bus is not None:
            self.bus.unsubscribe(self.resolve_topic_name(sub.topic), sub.callback)
        elif sub.shared:
            SHARED_INPUTS.leave(self, sub.shared_key, sub.callback)
            sub.shared_key = None
        else:
            self.destroy_subscription(sub.handle)
        sub.handle, sub.reliable = None, None

    def _offered_reliable(self, topic: str) -> bool | None:
        """Tell whether every publisher of ``topic`` offers reliable (None: no publisher)."""
        from rclpy.qos import ReliabilityPolicy

        infos = self.get_publishers_info_by_topic(self.resolve_topic_name(topic))
        if not infos:
            return None
        return all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)

    def _adapt_qos(self) -> None:
        """Timer: subscribe adaptive topics that got publishers, re-subscribe on a change."""
        with self._io_lock:
            if self._qos_timer is not None:  # None: deactivated meanwhile
                self._adapt_qos_locked()

    def _adapt_qos_locked(self) -> None:
        for sub in self._subs:
            if not isinstance(sub.qos, topics.AdaptiveQos):
                continue
            offered = self._offered_reliable(sub.topic)
            if offered is None or offered == sub.reliable:
                continue
            if sub.handle is not None:
                self.get_logger().info(
                    f'{sub.topic}: publishers now offer '
                    f'{"reliable" if offered else "best effort"}: subscribing again'
                )
                self._destroy_subscription(sub)
            self._create_subscription(sub)
            kind = 'reliable' if offered else 'best effort'
            self.counters[f'{sub.name}.qos_{kind.replace(" ", "_")}'] += 1

    def input_lost(self, name: str, count: int) -> None:
        """React to ``count`` samples of input ``name`` that DDS reports lost in transport."""

    def _event_callbacks(self, topic: str, qos, name: str = '') -> Any:
        from rclpy.event_handler import SubscriptionEventCallbacks

        def lost(event) -> None:
            # DDS saw a gap in the writer's sequence numbers (best effort): never delivered
            n = int(event.total_count_change)
            if n > 0:
                self.counters[f'{name or topic}.lost'] += n
                self.input_lost(name or topic, n)

        def incompatible(event) -> None:
            self.counters[f'qos.incompatible.{topic}'] += 1
            if topic in self._incompatible_logged:
                return
            self._incompatible_logged.add(topic)
            offered = [
                f'{i.qos_profile.reliability.name.lower()}/{i.qos_profile.durability.name.lower()}'
                for i in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))
            ]
            self.get_logger().warning(
                f'{topic}: incompatible QoS: this node requests '
                f'{qos.reliability.name.lower()}/{qos.durability.name.lower()}, the publishers '
                f'offer {", ".join(offered) or "?"} (set the reliability parameter to auto)'
            )

        return SubscriptionEventCallbacks(incompatible_qos=incompatible, message_lost=lost)

    # -- logging, counting, health -----------------------------------------------------
    def warn_throttled(self, key: str, message: str) -> None:
        """Count ``key`` and log ``message`` at most once per THROTTLE_S per key."""
        self.counters[key] += 1
        now = time.monotonic()
        if now - self._last_log.get(key, -1e9) >= THROTTLE_S:
            self._last_log[key] = now
            n = self.counters[key]
            self.get_logger().warning(f'{message} [{key}: {n} so far]')

    def odometry_frames_ok(self, msg) -> bool:
        """Check an Odometry's frames: header odom_frame, child base_frame (empty: as expected).

        A mismatch is counted as ``odom.frame`` and warned about (throttled): the poses of
        another frame would be used as if they were the robot's in the map frame.
        """
        frame, child = msg.header.frame_id.lstrip('/'), msg.child_frame_id.lstrip('/')
        want_frame, want_child = self.params['odom_frame'], self.params['base_frame']
        if frame not in ('', want_frame) or child not in ('', want_child):
            self.warn_throttled(
                'odom.frame',
                f'odometry of {frame!r} -> {child!r} refused: this node expects '
                f'{want_frame!r} -> {want_child!r} (parameters odom_frame, base_frame)',
            )
            return False
        return True

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def watch_inputs(self, *names: str) -> None:
        """Name the inputs whose silence /diagnostics reports (names as in ``accept``)."""
        self._watched = names

    def accept(self, name: str) -> None:
        """Count an input message ``name`` as accepted (``<name>.accepted``) and note its age.

        Every received message ends as exactly one of ``<name>.accepted``, a reason counter
        (``<name>.malformed``, ``<name>.invalid``, ...) or ``<name>.error``; /diagnostics
        reports ``<name>.age_s``, the time [s] (node clock) since the last accepted one.
        """
        self.counters[f'{name}.accepted'] += 1
        now = self._now()
        entry = self._inputs.get(name)
        if entry is None:
            self._inputs[name] = [now, 0.0]
            return
        dt = now - entry[0]
        if dt >= 0:
            entry[1] = dt if entry[1] == 0.0 else 0.9 * entry[1] + 0.1 * dt
        entry[0] = now

    def set_status(self, level: int, message: str) -> None:
        """Status reported on /diagnostics (OK, WARN, ERROR as ints or DiagnosticStatus bytes)."""
        if isinstance(level, bytes):
            level = int.from_bytes(level, 'little')
        self._status = (int(level), message)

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

    def health(self) -> tuple[int, str]:
        """(level, message) from the node's own status and the silence of its inputs."""
        level, message = self._status
        if self.lifecycle_state != 'active' or self._active_since is None or not self._watched:
            return level, message
        now = self._now()
        ages = {}
        for name in self._watched:
            entry = self._inputs.get(name)
            ages[name] = (now - self._active_since) if entry is None else (now - entry[0])
        if all(age > STALE_S for age in ages.values()):
            return max(level, STALE), 'no input for ' + ', '.join(
                f'{n} ({a:.0f} s)' for n, a in ages.items()
            )
        silent = []
        for name, age in ages.items():
            entry = self._inputs.get(name)
            period = 0.0 if entry is None else entry[1]
            if age > max(SILENT_PERIODS * period, MIN_SILENCE_S) and (entry or age > STALE_S):
                silent.append(f'{name} silent for {age:.1f} s' if entry else f'no {name} yet')
        if silent:
            return max(level, WARN), '; '.join(silent) + f' ({message})'
        return level, message

    def diagnostic_values(self) -> dict[str, Any]:
        """Extra key/values for /diagnostics; nodes override to add their own."""
        return {}

    def _publish_diagnostics(self) -> None:
        level, message = self.health()
        values: dict[str, Any] = {'lifecycle_state': self.lifecycle_state}
        values.update(sorted(self.counters.items()))
        for name, (n, total, worst) in sorted(self.timing.items()):
            values[f'{name}.time_mean_ms'] = f'{1e3 * total / max(n, 1):.3f}'
            values[f'{name}.time_max_ms'] = f'{1e3 * worst:.3f}'
        now = self._now()
        for name, (t, period) in sorted(self._inputs.items()):
            values[f'{name}.age_s'] = f'{now - t:.3f}'
            values[f'{name}.period_s'] = f'{period:.4f}'
        if self.lifecycle_state in ('inactive', 'active'):
            values.update(self.diagnostic_values())
        status = DiagnosticStatus(
            level=bytes([level]),
            name=f'terrain_som: {self.get_name()}',
            message=message,
            hardware_id='terrain_som',
            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)


class NodeStartError(RuntimeError):
    """A node could not start for a reason other than a bad parameter.

    E.g. a state directory of another descriptor profile; the message names the node and
    the cause, and the executables exit with code 2 after logging it (no traceback).
    """


def run_node(node_cls: type[TerrainSomNode], args: list[str] | None = None) -> int:
    """Entry point of a node executable: init, spin until Ctrl-C/SIGTERM, clean shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from terrain_som.ros.compose import executor_for, spin

    rclpy.init(args=args)
    node = None
    try:
        try:
            node = node_cls()
        except (ParameterValidationError, NodeStartError) as exc:
            rclpy.logging.get_logger(node_cls.NODE_NAME).error(str(exc))
            return 2
        executor = executor_for(1)
        executor.add_node(node)
        spin(executor, rclpy.get_default_context())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
