"""The terrain-type legend and cells as a visualization_msgs/MarkerArray (RViz).

Namespace ``cells``: one CUBE_LIST per type number (marker id = type number) with a
cube at every cell of that type, in the type's colour
(:data:`terrain_som.core.terrain_clustering.TYPE_COLOURS`), so RViz draws the type map with
one distinct colour per number.  Namespaces ``legend`` and ``legend_text``: a swatch and
the text "type N: 12.3 W (4567 cells)" per type, in a column right of the grid's seen
cells.  The array starts with a DELETEALL marker, so retired types disappear.  At most
:data:`MAX_CUBES` cells are drawn (an even subsample beyond that: building the points
costs about 1 us each); /terrain_som/terrain_types has them all.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from terrain_som.core.costmap_window import LegendEntry
from terrain_som.core.grid import GridGeometry
from terrain_som.core.terrain_clustering import TYPE_COLOURS
from terrain_som.ros.conversions import as_stamp

#: Height [m] of the legend lines and size of the swatches.
LEGEND_STEP = 0.5
#: Most cells drawn as cubes in one MarkerArray.
MAX_CUBES = 40_000


def _colour(number: int, alpha: float = 1.0) -> ColorRGBA:
    r, g, b = TYPE_COLOURS[number % len(TYPE_COLOURS)]
    return ColorRGBA(r=r, g=g, b=b, a=alpha)


def terrain_type_markers(
    types: np.ndarray,
    geometry: GridGeometry,
    legend: tuple[LegendEntry, ...],
    frame_id: str,
    stamp: Any = None,
) -> MarkerArray:
    """MarkerArray of a (ny, nx) type grid (-1 unseen) on ``geometry`` with its legend."""
    t = as_stamp(stamp)
    out = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    out.markers.append(clear)

    def marker(ns: str, mid: int, kind: int) -> Marker:
        m = Marker(ns=ns, id=int(mid), type=kind, action=Marker.ADD)
        m.header.frame_id = frame_id
        m.header.stamp = t
        m.pose.orientation.w = 1.0
        return m

    res = geometry.resolution
    seen = types >= 0
    if seen.any():
        rows, cols = np.nonzero(seen)
        if rows.size > MAX_CUBES:
            pick = np.linspace(0, rows.size - 1, MAX_CUBES).astype(np.int64)
            rows, cols = rows[pick], cols[pick]
        xy = geometry.centres(np.stack([rows, cols], axis=1))
        x_right, y_top = float(xy[:, 0].max()) + 1.0, float(xy[:, 1].max())
    else:
        rows = cols = np.zeros(0, dtype=np.int64)
        xy = np.zeros((0, 2))
        x1, y1 = geometry.extent[2:]
        x_right, y_top = x1 + 1.0, y1
    labels = types[rows, cols]
    for entry in legend:
        n = entry.number
        m = marker('cells', n, Marker.CUBE_LIST)
        m.scale.x = m.scale.y = res
        m.scale.z = 0.01
        m.color = _colour(n, 0.8)
        m.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in xy[labels == n]]
        out.markers.append(m)
    for i, entry in enumerate(legend):
        y = y_top - i * LEGEND_STEP
        sw = marker('legend', entry.number, Marker.CUBE)
        sw.pose.position.x, sw.pose.position.y = x_right, y
        sw.scale.x = sw.scale.y = 0.6 * LEGEND_STEP
        sw.scale.z = 0.01
        sw.color = _colour(entry.number)
        text = marker('legend_text', entry.number, Marker.TEXT_VIEW_FACING)
        text.scale.z = 0.6 * LEGEND_STEP
        text.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        text.text = f'type {entry.number}: {entry.mean_c1:.1f} W ({entry.cells} cells)'
        # RViz centres the text on its position: half a text width right of the swatch
        half_width = 0.3 * text.scale.z * len(text.text)
        text.pose.position.x, text.pose.position.y = x_right + 0.5 * LEGEND_STEP + half_width, y
        out.markers += [sw, text]
    return out
