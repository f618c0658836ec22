"""What every terrain_som node shares: lifecycle, parameters, I/O wiring and health.

A managed (lifecycle) node that declares and validates its parameters on configure, makes
its subscriptions and timers on activate through a transport (:mod:`.transport`: DDS or
the in-process bus) and reports its health (:mod:`.health`) on /diagnostics at about
1 Hz.  See docs/design/nodes.md.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from terrain_som.ros import topics
from terrain_som.ros.bus import LocalBus
from terrain_som.ros.nodes.health import OK, Health
from terrain_som.ros.nodes.transport import Periodic, Subscription, transport_for
from terrain_som.ros.params import (
    ParameterValidationError,
    declare_parameters,
    declare_spec,
    load_defaults,
    spec_of,
    unknown_overrides,
)
from terrain_som.ros.shared_input import SHARED_INPUTS

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


def _transition(during: str, succeeded: str, failed: str) -> Callable:
    """Decorate a transition callback: keep the label of the lifecycle state it moves to.

    ``during`` while it runs, then ``succeeded`` or ``failed`` by its result, as rcl's
    state machine does; an exception leads rcl to ``on_error`` (errorprocessing).
    """

    def wrap(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def inner(self, state: LifecycleState) -> TransitionCallbackReturn:
            self._lifecycle_label = during
            result = fn(self, state)
            self._lifecycle_label = succeeded if result == SUCCESS else failed
            return result

        return inner

    return wrap


class TerrainSomNode(LifecycleNode):
    """rclpy lifecycle node with validated parameters, managed I/O, counters and health."""

    #: Name of the node and of its section in config/terrain_som.yaml.
    NODE_NAME = ''

    def __init__(self, bus: LocalBus | None = None, **kwargs: Any) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        self.bus = bus
        self.transport = transport_for(self, bus)
        self.monitor = Health(lambda message: self.get_logger().warning(message))
        self.params: dict[str, Any] = {}
        self.counters = self.monitor.counters
        self.timing = self.monitor.timing  # callback -> [n, total s, max s]
        self._subs: list[Subscription] = []
        self._periodics: list[Periodic] = []
        self._own_publishers: list[Any] = []
        self._own_services: list[Any] = []
        self._configure_error: Exception | None = None
        self._lifecycle_label = 'unconfigured'
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        autostart = declare_spec(
            self,
            spec_of(self.NODE_NAME, 'autostart'),
            bool(load_defaults(self.NODE_NAME).get('autostart', True)),
        )
        if autostart:
            # A node that cannot start is not left in the graph: without this, its rcl
            # node (and its context's DDS participant) lives on for as long as the
            # exception is referenced, and other processes still see its name.
            with contextlib.ExitStack() as on_error:
                on_error.callback(self.destroy_node)
                self.start()
                on_error.pop_all()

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
        """'unconfigured', 'inactive', 'active' or 'finalized' (or a transition).

        Kept by the transition callbacks (:func:`_transition`): rclpy 7.1 has no public
        accessor of a lifecycle node's current state.
        """
        return self._lifecycle_label

    @_transition('errorprocessing', 'unconfigured', 'finalized')
    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        return super().on_error(state)

    @_transition('configuring', 'inactive', 'unconfigured')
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

    @_transition('activating', 'active', 'inactive')
    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.transport.start(self._subs, self._periodics)
        self.monitor.active_since = self.transport.now()
        self.set_status(OK, 'active')
        result = super().on_activate(state)  # enables the lifecycle publishers
        self.activated()
        return result

    @_transition('deactivating', 'inactive', 'active')
    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_io()
        self.deactivated()
        self.set_status(OK, 'inactive')
        return super().on_deactivate(state)

    @_transition('cleaningup', 'unconfigured', 'inactive')
    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.set_status(OK, 'unconfigured')
        return super().on_cleanup(state)

    @_transition('shuttingdown', 'finalized', 'finalized')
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
        self.transport.stop(self._subs, self._periodics)
        self.monitor.active_since = None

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
                return self.transport.rate(per)
        return self.params[name]

    def _on_parameters(self, changed: dict[str, Any]) -> None:
        for per in self._periodics:
            if per.rate_param in changed:
                per.period = 1.0 / float(changed[per.rate_param])
                self.transport.retime(per)
        self.apply_parameters(changed)

    # -- wiring (the transport makes it on activation) ---------------------------------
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
            Subscription(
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
        pub = self.transport.publisher(
            self.create_lifecycle_publisher(msg_type, topic, qos), topic
        )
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
            Periodic(period, self.guarded(callback.__name__)(callback), rate_param, steady=steady)
        )

    def input_lost(self, name: str, count: int) -> None:
        """React to ``count`` samples of input ``name`` that DDS reports lost in transport."""

    # -- logging, counting, health (kept by self.monitor) ------------------------------
    def warn_throttled(self, key: str, message: str) -> None:
        """Count ``key`` and log ``message`` at most once per THROTTLE_S per key."""
        self.monitor.warn_throttled(key, message)

    def subscribe_odometry(self, qos) -> None:
        """Ask for the process's shared odometry subscription, handled by ``self.on_odom``."""
        self.subscribe(Odometry, topics.ODOM, self.on_odom, qos, shared=True)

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
        self.monitor.watched = names

    def accept(self, name: str) -> None:
        """Count an input message ``name`` as accepted (``<name>.accepted``) and note its age.

        Every received message ends as exactly one of ``<name>.accepted``, a reason counter
        (``<name>.malformed``, ``<name>.invalid``, ...) or ``<name>.error``; /diagnostics
        reports ``<name>.age_s``, the time [s] since the last accepted one (node clock; bag
        time under a local bus, as its periodics).
        """
        self.monitor.accept(name, self.transport.now())

    def set_status(self, level: int, message: str) -> None:
        """Status reported on /diagnostics (OK, WARN, ERROR as ints or DiagnosticStatus bytes)."""
        self.monitor.set_status(level, message)

    def guarded(self, name: str) -> Callable:
        """Decorate a callback: time it, count it, and never let an exception escape."""
        return self.monitor.guarded(name)

    def health(self) -> tuple[int, str]:
        """(level, message) from the node's own status and the silence of its inputs."""
        return self.monitor.level(self.transport.now(), self.lifecycle_state == 'active')

    def diagnostic_values(self) -> dict[str, Any]:
        """Extra key/values for /diagnostics; nodes override to add their own."""
        return {}

    def _publish_diagnostics(self) -> None:
        level, message = self.health()
        values: dict[str, Any] = {'lifecycle_state': self.lifecycle_state}
        values.update(self.monitor.values(self.transport.now()))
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


def run_node(
    node_cls: type[TerrainSomNode],
    args: list[str] | None = None,
    parameter_overrides: list | None = None,
    started: Callable[[TerrainSomNode], None] | None = None,
) -> int:
    """Entry point of a node executable: init, spin until Ctrl-C/SIGTERM, clean shutdown.

    ``parameter_overrides`` (rclpy Parameters) come before the command line's;
    ``started(node)`` runs once the node is up (e.g. a line saying what it serves).
    Returns 2 when the node cannot start (bad parameters), after logging why.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from terrain_som.ros.compose import executor_for, spin

    rclpy.init(args=args)
    node = None
    try:
        try:
            node = node_cls(parameter_overrides=list(parameter_overrides or ()))
        except (ParameterValidationError, NodeStartError) as exc:
            rclpy.logging.get_logger(node_cls.NODE_NAME).error(str(exc))
            return 2
        executor = executor_for(1)
        executor.add_node(node)
        if started is not None:
            started(node)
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
