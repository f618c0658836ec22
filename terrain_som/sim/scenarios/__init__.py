"""The simulator's scenarios: sensor walks (yard, mats) and descriptor sets (trails, zigzag).

One module per concept: :mod:`.walk` (the walk engine and ground-truth sidecar),
:mod:`.yard`, :mod:`.mats`, :mod:`.terrain_walk`, :mod:`.trails`, :mod:`.trails_io`,
:mod:`.zigzag`.  The public names are re-exported here.  See docs/design/sim.md.
"""

from terrain_som.sim.scenarios.mats import (
    MATS,
    MatsSimulation,
    generate_mats,
)
from terrain_som.sim.scenarios.terrain_walk import generate_terrain_walk
from terrain_som.sim.scenarios.trails import (
    TrailsDataset,
    generate_trails,
    sample_cell_points,
    terrain_descriptors,
)
from terrain_som.sim.scenarios.trails_io import DATASET_COLUMNS, load_trails, save_trails
from terrain_som.sim.scenarios.walk import (
    BATTERY_FRAME,
    IMU_FRAME,
    LAYOUT_RES,
    STAMP_ORIGIN_NS,
    CyclePlan,
    Layout,
    LayoutSimulation,
    WalkSimulation,
    densify,
    plan_cycles,
    serpentine,
    stamp_ns,
    write_ground_truth,
)
from terrain_som.sim.scenarios.yard import (
    YARD,
    YARD_DEMO_GOAL,
    YARD_DEMO_START,
    YardSimulation,
    generate_yard,
    yard_route,
    yard_world,
)
from terrain_som.sim.scenarios.zigzag import (
    ZIGZAG_AREAS,
    ZIGZAG_GOAL,
    ZIGZAG_SHAPE,
    ZIGZAG_START,
    generate_zigzag,
    save_zigzag,
    zigzag_terrain,
)

__all__ = [
    'BATTERY_FRAME',
    'DATASET_COLUMNS',
    'IMU_FRAME',
    'LAYOUT_RES',
    'MATS',
    'STAMP_ORIGIN_NS',
    'YARD',
    'YARD_DEMO_GOAL',
    'YARD_DEMO_START',
    'ZIGZAG_AREAS',
    'ZIGZAG_GOAL',
    'ZIGZAG_SHAPE',
    'ZIGZAG_START',
    'CyclePlan',
    'MatsSimulation',
    'TrailsDataset',
    'Layout',
    'LayoutSimulation',
    'WalkSimulation',
    'YardSimulation',
    'densify',
    'generate_mats',
    'generate_terrain_walk',
    'generate_trails',
    'generate_yard',
    'generate_zigzag',
    'load_trails',
    'plan_cycles',
    'sample_cell_points',
    'save_trails',
    'save_zigzag',
    'serpentine',
    'stamp_ns',
    'terrain_descriptors',
    'write_ground_truth',
    'yard_route',
    'yard_world',
    'zigzag_terrain',
]
