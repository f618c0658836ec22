"""planner_node: the path of least equation-(4) cost from the robot to /goal_pose.

Subscribes /terrain_som/costmap (de-scaled with cost_min/cost_max/occupancy_max; 100 is
impassable, -1 unknown), /odom (start = the
robot's current position) and /goal_pose; replans when a new costmap or goal arrives, or
the robot enters another cell (:class:`terrain_som.core.planner.ReplanPolicy`), and
publishes /terrain_som/path (one pose per cell centre, oriented along the motion; no
poses when no path exists).  The search is :func:`terrain_som.core.planner.plan`.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path

from terrain_som.core.costmap import CostScale
from terrain_som.core.grid import GridGeometry
from terrain_som.core.planner import ReplanPolicy, plan
from terrain_som.ros import topics
from terrain_som.ros.conversions import (
    ConversionError,
    grid_info,
    occupancy_grid_to_array,
    yaw_to_quaternion,
)
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.nodes.health import OK, WARN

#: While a path exists, a move of the robot to another cell replans at most this often [s].
REPLAN_PERIOD_S = 1.0  # the rule: terrain_som.core.planner.ReplanPolicy


class PlannerNode(TerrainSomNode):
    """Plans on the latest costmap from the latest odometry pose to the latest goal."""

    NODE_NAME = 'planner_node'

    def setup(self) -> None:
        self.cost: np.ndarray | None = None
        self.grid: GridGeometry | None = None
        self.start_xy: tuple[float, float] | None = None
        self.goal: PoseStamped | None = None
        self.raw: np.ndarray | None = None  # the last costmap's OccupancyGrid values
        self.last_result = None
        self.policy = ReplanPolicy(REPLAN_PERIOD_S)  # node-clock seconds
        self.pub = self.publisher(Path, topics.PATH, topics.latched_qos())
        self.subscribe(OccupancyGrid, topics.COSTMAP, self.on_costmap, topics.latched_qos())
        self.subscribe_odometry(topics.pose_qos(self.params['input_reliability']))
        self.subscribe(PoseStamped, topics.GOAL, self.on_goal, topics.reliable_qos(10))
        self.watch_inputs('costmap', 'odom')
        self.set_status(WARN, 'waiting for a costmap, odometry and a goal')

    def apply_parameters(self, changed: dict) -> None:
        if self.cost is not None and self.raw is not None:  # re-read the last costmap
            self.cost = CostScale(self.params['cost_min'], self.params['cost_max']).from_occupancy(
                self.raw
            )
        self.replan()

    def on_costmap(self, msg: OccupancyGrid) -> None:
        p = self.params
        try:
            values = occupancy_grid_to_array(msg)
            info = grid_info(msg)
            # the grid's cells; refuses an empty grid and a non-finite origin
            grid = GridGeometry(info.resolution, (info.origin_x, info.origin_y), values.shape)
            scale = CostScale(p['cost_min'], p['cost_max'], p['occupancy_max'])
            cost = scale.from_occupancy(values)
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('costmap.malformed', f'costmap dropped: {exc}')
            return
        self.accept('costmap')
        self.grid, self.cost, self.raw = grid, cost, values.copy()
        self.replan()

    def on_odom(self, msg: Odometry) -> None:
        if not self.odometry_frames_ok(msg):
            return
        pp = msg.pose.pose.position
        if math.isfinite(pp.x) and math.isfinite(pp.y):
            self.start_xy = (pp.x, pp.y)
            self.accept('odom')
            self._replan_if_moved()
        else:
            self.warn_throttled('odom.invalid', 'odometry with NaN/inf position dropped')

    def on_goal(self, msg: PoseStamped) -> None:
        if msg.header.frame_id not in ('', self.params['map_frame']):
            self.warn_throttled(
                'goal.frame',
                f'goal in frame {msg.header.frame_id!r} ignored: '
                f'goals must be in {self.params["map_frame"]!r}',
            )
            return
        gp = msg.pose.position
        if not (math.isfinite(gp.x) and math.isfinite(gp.y)):
            self.warn_throttled('goal.invalid', 'goal with NaN/inf position ignored')
            return
        self.goal = msg
        self.accept('goal')
        self.replan()

    def _replan_if_moved(self) -> None:
        """Replan from the robot's new cell: at once after a failure, else at most at 1 Hz."""
        if self.grid is None or self.goal is None:
            return
        if self.policy.due(self.grid.cell(*self.start_xy), self._now()):
            self.replan()

    def replan(self) -> None:
        if self.cost is None or self.goal is None or self.start_xy is None:
            return
        grid = self.grid
        start, now = grid.cell(*self.start_xy), self._now()
        goal = grid.cell(self.goal.pose.position.x, self.goal.pose.position.y)
        path = Path()
        path.header.frame_id = self.params['map_frame']
        path.header.stamp = self.get_clock().now().to_msg()
        if start is None or goal is None:
            which = 'start' if start is None else 'goal'
            self.last_result = None
            self.policy.planned(start, now, ok=False)
            self.warn_throttled(f'plan.{which}_outside', f'no path: {which} is outside the map')
            self.set_status(WARN, f'no path: {which} is outside the map')
            self.pub.publish(path)
            return
        unknown = (
            'impassable'
            if self.params['unknown_policy'] == 'impassable'
            else self.params['cost_max']
        )
        result = plan(self.cost, start, goal, resolution=grid.resolution, unknown=unknown)
        self.last_result = result
        self.policy.planned(start, now, ok=result.ok)
        if not result.ok:
            self.warn_throttled(f'plan.{result.status}', f'no path: {result.message}')
            self.set_status(WARN, f'no path: {result.message}')
            self.pub.publish(path)
            return
        xy = grid.centres(result.cells)
        for i, (x, y) in enumerate(xy):
            j = min(i + 1, len(xy) - 1)
            k = j - 1 if j == i else i
            yaw = math.atan2(xy[j][1] - xy[k][1], xy[j][0] - xy[k][0]) if len(xy) > 1 else 0.0
            ps = PoseStamped()
            ps.header = path.header
            ps.pose.position.x, ps.pose.position.y = float(x), float(y)
            ps.pose.orientation = yaw_to_quaternion(yaw)
            path.poses.append(ps)
        self.pub.publish(path)
        self.counters['path.published'] += 1
        self.set_status(OK, f'path of {len(xy)} cells, eq. (4) cost {result.cost:.2f}')


def main(args: list[str] | None = None) -> int:
    """Run planner_node alone (``ros2 run terrain_som planner_node``)."""
    return run_node(PlannerNode, args)
