"""The lightness scenario ``mats``: flat neutral terrains that differ in lightness and cost.

A 6 m x 4 m light grey floor (``flat_floor``, 10.6 W in Table 1) with a dark mat
(terrain ``black_fabric_floor``, 13.2 W) lying across the straight line from the start to
the goal.  The mat is flat and has the floor's hue: material ``dark_mat`` of
:data:`terrain_som.sim.world.MATERIALS` (CIELAB L* 13 against the floor's 58, the same a*,
b* and texture), so shape and a*, b* -- the paper's d_sa -- cannot tell it from the floor;
only lightness can.  The route is a serpentine of seven passes, one of them along the
mat, so the robot learns both terrains; the demo pair (start, goal) is on the mat's axis,
where the cheapest path under the true costs goes round the mat.
"""

from __future__ import annotations

from terrain_som.sim.scenarios.walk import Layout, LayoutSimulation
from terrain_som.sim.world import PatchSpec

#: The dark mat lies 4 m along the start-goal line, 0.8 m across it.  The route: seven
#: passes (x_from, x_to, y), the fourth along the mat's axis; the others keep 0.3 m from
#: its edges, farther than the footprint (0.15 m) sweeps, so no cycle on the floor pairs
#: its cost with mat cells.
MATS = Layout(
    extent=(0.0, 0.0, 6.0, 4.0),
    patches=(PatchSpec('black_fabric_floor', 1.0, 1.6, 5.0, 2.4, ('floor', None, 'dark_mat')),),
    passes=(
        (0.3, 5.7, 0.4),
        (5.7, 0.3, 0.85),
        (0.3, 5.7, 1.3),
        (5.7, 0.3, 2.0),
        (0.3, 5.7, 2.7),
        (5.7, 0.3, 3.15),
        (0.3, 5.7, 3.6),
    ),
    demo_start=(0.3, 2.0),
    demo_goal=(5.7, 2.0),
)


class MatsSimulation(LayoutSimulation):
    """The lightness scenario: the mats world, its serpentine route, the RGB-D camera."""

    scenario = 'mats'
    layout = MATS


#: Create the ``mats`` scenario for ``seed``; ``duration_s`` [s] cuts the route short.
generate_mats = MatsSimulation
