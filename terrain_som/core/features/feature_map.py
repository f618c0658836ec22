"""The feature node's core: the feature grid, the rolling window that moves it, the placer.

:class:`FeatureMap` places clouds at their stamps (odometry, extrinsic or TF:
:class:`~terrain_som.core.features.placement.CloudPlacer`), integrates them into a
:class:`~terrain_som.core.features.cells.FeatureGrid` (map frame, metres) that follows
the robot (:class:`~terrain_som.core.grid.RollingWindow`) and gives the cell features
when something changed.  Thread-safe: clouds may be integrated in a worker thread while
odometry moves the grid.  ROS-free; the node converts messages (docs/design/features.md).
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from terrain_som.core.features.cells import FeatureGrid, FeatureSet
from terrain_som.core.features.placement import CloudPlacer, Placement
from terrain_som.core.grid import GridGeometry, RollingWindow


class FeatureMap:
    """Clouds + odometry -> per-cell features on a grid that follows the robot.

    ``geometry`` is the initial grid; ``recentre_margin`` [m] (None: fixed grid) the
    distance to an edge at which it re-centres on the robot; ``min_points`` points for a
    cell to have features; ``placer`` places clouds in the map frame.
    """

    def __init__(
        self,
        geometry: GridGeometry,
        min_points: int,
        placer: CloudPlacer,
        recentre_margin: float | None = None,
    ) -> None:
        self.grid = FeatureGrid.from_geometry(geometry, min_points)
        margin = 0.0 if recentre_margin is None else recentre_margin
        self.window = RollingWindow(self.grid.geometry, margin, recentre_margin is not None)
        self.placer = placer
        #: True when the features changed since :meth:`take_features`.
        self.dirty = False
        #: Stamp (as given to :meth:`integrate`) of the newest cloud integrated, or None.
        self.data_stamp: Any = None
        self._data_time = -math.inf
        self._lock = threading.Lock()  # the grid is integrated in a worker, moved and read here

    @property
    def min_points(self) -> int:
        """Points for a cell to have features."""
        return self.grid.min_points

    @min_points.setter
    def min_points(self, value: int) -> None:
        with self._lock:
            self.grid.min_points = int(value)

    def observe_odometry(
        self, stamp: float, position, orientation
    ) -> tuple[bool, list[tuple[Any, Placement]]]:
        """Take a base pose [s, m, quaternion x, y, z, w]: (accepted, held clouds now placed).

        An accepted pose also moves the grid when the robot nears its edge.
        """
        accepted, ready = self.placer.add_odometry(stamp, position, orientation)
        if accepted and self.window.update(position[0], position[1]) is not None:
            with self._lock:
                self.grid.move_to(self.window.geometry)
                self.dirty = True
        return accepted, ready

    def place(self, stamp: float, frame_id: str, item: Any) -> Placement:
        """Place a cloud stamped ``stamp`` [s] (``item`` comes back later if it waits)."""
        return self.placer.place(stamp, frame_id, item)

    def integrate(
        self,
        xyz: np.ndarray,
        rgb: np.ndarray | None,
        placement: Placement,
        in_map: bool,
        max_range: float,
        min_range: float,
        stamp: float,
        stamp_msg: Any = None,
    ) -> int:
        """Integrate a placed cloud; return the points accepted.

        ``xyz`` in the sensor frame (range filtered) or, ``in_map``, the map frame;
        ``stamp`` [s]; ``stamp_msg`` is kept as :attr:`data_stamp` when it is the newest.
        """
        with self._lock:
            accepted = self.grid.integrate_cloud(
                xyz,
                rgb,
                transform=placement.transform,
                max_range=math.inf if in_map else max_range,
                min_range=0.0 if in_map else min_range,
            )
            if accepted:
                self.dirty = True
                if stamp > self._data_time:
                    self._data_time, self.data_stamp = stamp, stamp_msg
        return accepted

    def take_features(self, radius: int = 0) -> tuple[FeatureSet, Any] | None:
        """(features of the complete cells, :attr:`data_stamp`) if changed, else None.

        ``radius`` [cells]: support of each cell's features (FeatureGrid.descriptors).
        """
        with self._lock:
            if not self.dirty:
                return None
            self.dirty = False
            return self.grid.descriptors(radius=radius), self.data_stamp
