"""The composed graph: the five nodes in one process, their executor and its spin loop.

Also the packaged large-data Fast DDS profile (multi-megabyte best-effort clouds on one
machine) that ``terrain_som run`` uses unless the environment names one.
"""

from __future__ import annotations

NODE_NAMES = (
    'feature_node',
    'proprioception_node',
    'learner_node',
    'costmap_node',
    'planner_node',
)


def node_classes() -> dict:
    """Node name -> node class, imported on demand (rclpy is loaded only here)."""
    from terrain_som.ros.nodes.costmap_node import CostmapNode
    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.nodes.learner_node import LearnerNode
    from terrain_som.ros.nodes.planner_node import PlannerNode
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    classes = (FeatureNode, ProprioceptionNode, LearnerNode, CostmapNode, PlannerNode)
    return {c.NODE_NAME: c for c in classes}


def create_nodes(names=NODE_NAMES, context=None, autostart: bool = True) -> list:
    """Instantiate the named nodes (rclpy must be initialised); active unless not autostart."""
    from rclpy.parameter import Parameter

    classes = node_classes()
    over = [] if autostart else [Parameter('autostart', value=False)]
    return [classes[n](context=context, parameter_overrides=over) for n in names]


#: Environment variables through which Fast DDS 2.x (Jazzy) and 3.x find an XML profile.
FASTDDS_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def fastdds_profile() -> str | None:
    """Path of the packaged large-data Fast DDS profile (None if it cannot be found)."""
    from terrain_som.ros.params import config_path

    try:
        path = config_path().parent / 'fastdds_large_data.xml'
    except FileNotFoundError:
        return None
    return str(path) if path.is_file() else None


def use_fastdds_profile(environ=None) -> str | None:
    """Point Fast DDS at the packaged profile unless one is set; return the one in use."""
    import os

    environ = os.environ if environ is None else environ
    for var in FASTDDS_PROFILE_VARIABLES:
        if environ.get(var):
            return environ[var]
    if environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return None
    path = fastdds_profile()
    if path is not None:
        for var in FASTDDS_PROFILE_VARIABLES:
            environ[var] = path
    return path


#: Executors of the composed graph (``terrain_som run --executor``).
EXECUTORS = ('single', 'multi', 'events')
#: The default executor of one thread (``terrain_som run``, the node executables).
DEFAULT_EXECUTOR = 'events'


def executor_for(threads: int = 1, context=None, kind: str | None = None):
    """Executor of the composed graph: ``kind`` single, multi (``threads``) or events.

    Without ``kind``: :data:`DEFAULT_EXECUTOR` for 1 thread, else multi-threaded.
    rclpy's MultiThreadedExecutor rebuilds its wait set in Python for every callback; on
    the 2-core machine it spent about half of the process's time there under the soak
    load (py-spy), and the stamp-to-grid latency of clouds was 180-250 ms at the median
    against 26 ms with the SingleThreadedExecutor (terrain_som bench soak, 1 min each).
    The SingleThreadedExecutor rebuilds it too, once per callback (about half of the
    executor thread under the soak at IMU 400 Hz, cProfile); rclpy's EventsExecutor
    (rclpy.experimental, C++) does not.  Spin it with :func:`spin`: its ``spin()`` holds
    the GIL while it waits, so every other Python thread (the learner's refit) starves.
    """
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    if threads < 1:
        raise ValueError(f'threads must be >= 1, got {threads}')
    if kind is None:
        kind = DEFAULT_EXECUTOR if threads == 1 else 'multi'
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind == 'multi':
        return MultiThreadedExecutor(num_threads=max(threads, 2), context=context)
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    raise ValueError(f'executor must be one of {", ".join(EXECUTORS)}, got {kind!r}')


#: Longest wait [s] of one turn of :func:`spin` (how soon a stop request is seen).
SPIN_TURN_S = 0.1


def spin(executor, context, stop=None) -> None:
    """Spin ``executor`` until ``context`` shuts down (or ``stop``, an Event, is set).

    Short ``spin_once`` turns, never ``executor.spin()``: the EventsExecutor's spin holds
    the GIL while it waits (seen here: a publisher thread beside it never ran again), and
    Executor.shutdown() racing spin() can leave the spinning thread waiting forever.
    """
    while context.ok() and (stop is None or not stop.is_set()):
        executor.spin_once(timeout_sec=SPIN_TURN_S)


def destroy_nodes(nodes) -> None:
    """Close (learner: save) and destroy nodes, last created first."""
    for node in reversed(nodes):
        close = getattr(node, 'close', None)
        if close:
            close()
        node.destroy_node()
