"""Placing clouds in the map frame: the sensor pose at the cloud's stamp, or a short wait.

A map-frame cloud is placed as it is; any other with the base_link odometry pose
interpolated at its stamp composed with the base_link -> sensor extrinsic (from TF when
it knows the frame, else the static ``base_T_sensor``).  A cloud newer than the newest
odometry waits for it (the newest ``waiting`` ones).  Details: docs/design/features.md.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from terrain_som.core.poses import PoseBuffer

#: Clouds held while odometry catches up with their stamp.
WAITING_CLOUDS = 2


class PlaceOutcome(enum.Enum):
    """What :meth:`CloudPlacer.place` decided for a cloud."""

    PLACED = 'placed'  # transform known: integrate now
    WAITING = 'waiting'  # newer than the newest odometry: held
    NO_ODOMETRY = 'no_odometry'  # no odometry received yet
    OUTSIDE_BUFFER = 'outside_buffer'  # stamp outside the odometry buffer
    NO_TRANSFORM = 'no_transform'  # the transform source knows the frame, not at this stamp


@dataclass(frozen=True)
class Placement:
    """Outcome of placing one cloud; ``transform`` is map_T_sensor (4x4) when PLACED.

    ``stale`` is a held item dropped to make room for this one (or None).
    """

    outcome: PlaceOutcome
    transform: np.ndarray | None = None
    stale: Any = None
    extrinsic: str = ''  # 'tf', 'parameters' or 'map frame' (PLACED); why not (NO_TRANSFORM)


class CloudPlacer:
    """Pose of a cloud's sensor in the map frame from odometry and a static extrinsic.

    ``map_frame``: clouds with this frame_id are already placed; ``base_T_sensor``: 4x4
    extrinsic; ``odom_buffer`` [s]: span of odometry kept; ``waiting``: clouds held.
    """

    def __init__(
        self,
        map_frame: str,
        base_T_sensor: np.ndarray,
        odom_buffer: float = 5.0,
        waiting: int = WAITING_CLOUDS,
        base_frame: str = 'base_link',
        transforms: Any = None,
    ) -> None:
        if int(waiting) < 1:
            raise ValueError(f'waiting must be >= 1, got {waiting}')
        self.map_frame = str(map_frame)
        self.base_frame = str(base_frame)
        #: A transform source: ``knows(frame)`` and ``lookup(target, source, stamp) ->
        #: (target_T_source | None, why)`` (terrain_som.ros.tf), or None.
        self.transforms = transforms
        self.base_T_sensor = np.asarray(base_T_sensor, dtype=np.float64).reshape(4, 4)
        self.poses = PoseBuffer(odom_buffer)
        self.waiting = int(waiting)
        self._held: deque[tuple[float, str, Any]] = deque()

    def add_odometry(
        self, stamp: float, position, orientation
    ) -> tuple[bool, list[tuple[Any, Placement]]]:
        """Add a base_link pose [m, quaternion]; return (accepted, held items now placed).

        A non-finite pose or a zero quaternion is refused (accepted False, nothing placed).
        """
        if not self.poses.add(stamp, position, orientation):
            return False, []
        latest = self.poses.latest().stamp
        ready = []
        while self._held and self._held[0][0] <= latest:
            t, frame, item = self._held.popleft()
            ready.append((item, self._lookup(t, frame)))
        return True, ready

    def place(self, stamp: float, frame_id: str, item: Any) -> Placement:
        """Place a cloud (``item`` is returned later if it has to wait) stamped ``stamp`` [s]."""
        if frame_id == self.map_frame:
            return Placement(PlaceOutcome.PLACED, np.eye(4), extrinsic='map frame')
        latest = self.poses.latest()
        if latest is not None and latest.stamp < stamp <= latest.stamp + self.poses.span:
            stale = None
            if len(self._held) == self.waiting:
                stale = self._held.popleft()[2]
            self._held.append((stamp, frame_id, item))
            return Placement(PlaceOutcome.WAITING, stale=stale)
        return self._lookup(stamp, frame_id)

    def _lookup(self, stamp: float, frame_id: str) -> Placement:
        tf = self.transforms
        base_T_sensor, extrinsic = self.base_T_sensor, 'parameters'
        if tf is not None and frame_id and tf.knows(frame_id):
            map_T_sensor, _ = tf.lookup(self.map_frame, frame_id, stamp)
            if map_T_sensor is not None:  # TF holds the robot's motion too
                return Placement(PlaceOutcome.PLACED, map_T_sensor, extrinsic='tf')
            base_T_sensor, why = tf.lookup(self.base_frame, frame_id, stamp)
            if base_T_sensor is None:
                return Placement(PlaceOutcome.NO_TRANSFORM, extrinsic=why)
            extrinsic = 'tf'
        pose = self.poses.at(stamp)
        if pose is None:
            outcome = (
                PlaceOutcome.NO_ODOMETRY if not len(self.poses) else PlaceOutcome.OUTSIDE_BUFFER
            )
            return Placement(outcome)
        return Placement(PlaceOutcome.PLACED, pose.matrix() @ base_T_sensor, extrinsic=extrinsic)

    @property
    def held(self) -> int:
        """Number of clouds waiting for odometry."""
        return len(self._held)

    @property
    def held_stamps(self) -> list[float]:
        """Stamps [s] of the clouds waiting for odometry, oldest first."""
        return [t for t, _, _ in self._held]
