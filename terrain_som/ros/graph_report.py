"""A report of the running graph from rclpy's graph API (``terrain_som inspect``).

Every topic with its type, publisher and subscriber counts and its rate [Hz] over a
listening time [s]; one line each about the latest model and costmap (both latched) and
the nodes' /diagnostics.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from terrain_som.ros import topics as contract


def summarise_costmap(values: np.ndarray, info: dict) -> str:
    """One line about an OccupancyGrid: size, resolution, known share, value range."""
    known = values >= 0
    rng = f'{values[known].min()}..{values[known].max()}' if known.any() else 'none'
    return (
        f'{values.shape[1]} x {values.shape[0]} cells at {info["resolution"]:.3f} m, '
        f'origin ({info["origin_x"]:.2f}, {info["origin_y"]:.2f}) m, '
        f'{100.0 * known.mean():.1f} % known, values {rng}'
    )


def summarise_model(protos: np.ndarray) -> str:
    """One line about the SOM prototypes: lattice and the c1 range they predict."""
    rows, cols, dim = protos.shape
    c1 = protos[..., 5]
    return f'{rows} x {cols} lattice, dim {dim}, prototype c1 {c1.min():.2f}..{c1.max():.2f} W'


def report_graph(duration: float) -> None:
    """Listen ``duration`` [s] (rclpy not initialised yet) and print the report."""
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    from terrain_som.ros.bag import message_class
    from terrain_som.ros.conversions import grid_info, multiarray_to_array, occupancy_grid_to_array

    rclpy.init(args=['terrain_som_inspect'])
    node = rclpy.create_node('terrain_som_inspect')
    try:
        end = time.monotonic() + min(1.0, duration)
        while time.monotonic() < end:  # let discovery happen
            rclpy.spin_once(node, timeout_sec=0.1)
        names = node.get_topic_names_and_types()
        counts: dict[str, int] = {}
        latest: dict[str, object] = {}
        health: dict[str, object] = {}
        for name, types in names:
            try:
                cls = message_class(types[0])
            except (ImportError, AttributeError, ValueError):
                continue
            qos = (
                contract.latched_qos()
                if name in {contract.absolute(t) for t in contract.LATCHED_TOPICS}
                else qos_profile_sensor_data
            )

            def cb(msg, name=name):
                counts[name] = counts.get(name, 0) + 1
                latest[name] = msg
                for st in getattr(msg, 'status', ()) if name == contract.DIAGNOSTICS else ():
                    health[st.name] = st

            node.create_subscription(cls, name, cb, qos)
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration:
            rclpy.spin_once(node, timeout_sec=0.05)
        dt = time.monotonic() - t0
        print(f'{"topic":<32} {"type":<36} {"pubs":>4} {"subs":>4} {"rate Hz":>8}')
        for name, types in sorted(names):
            print(
                f'{name:<32} {types[0]:<36} {node.count_publishers(name):>4} '
                f'{max(node.count_subscribers(name) - 1, 0):>4} '
                f'{counts.get(name, 0) / dt:>8.2f}'
            )
        print(
            '\nnodes: '
            + ', '.join(
                sorted(
                    n
                    for n, _ in node.get_node_names_and_namespaces()
                    if n != 'terrain_som_inspect'
                )
            )
        )
        model, costmap = contract.absolute(contract.MODEL), contract.absolute(contract.COSTMAP)
        if model in latest:
            print('model:   ' + summarise_model(multiarray_to_array(latest[model])))
        if costmap in latest:
            msg = latest[costmap]
            print('costmap: ' + summarise_costmap(occupancy_grid_to_array(msg), grid_info(msg)))
        levels = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
        for st in (health[k] for k in sorted(health)):
            kv = ', '.join(f'{v.key}={v.value}' for v in st.values)
            level = levels.get(
                int.from_bytes(bytes(st.level), 'little')
                if isinstance(st.level, bytes)
                else int(st.level),
                st.level,
            )
            print(f'{st.name} [{level}] {st.message}: {kv}')
    finally:
        node.destroy_node()
        rclpy.shutdown()
    sys.stdout.flush()
