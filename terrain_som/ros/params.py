"""Parameter declarations of every node: type, allowed range and meaning.

Default values live in one place, ``config/terrain_som.yaml`` (a standard ROS 2 params
file); this module holds what the YAML cannot: the type, range, description and whether a
parameter may change at run time.  :func:`declare_parameters` declares a node's parameters
with descriptors, validates the effective values at start (a bad value stops the node with
a message naming the parameter and its allowed range) and validates run-time changes in a
set-parameters callback the same way.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from terrain_som.core.grid import GridGeometry

PACKAGE = 'terrain_som'
SHARED = '/**'


@dataclass(frozen=True)
class ParamSpec:
    """Type and constraints of one parameter (the default comes from the YAML file)."""

    name: str
    type: type
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    exclusive_low: bool = False

    def check(self, value: Any) -> str | None:
        """Return None if ``value`` is allowed, else a message naming the parameter."""
        if self.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, self.type) or isinstance(value, bool) != (self.type is bool):
            return f'parameter {self.name!r} must be a {self.type.__name__}, got {value!r}'
        if self.type in (int, float):
            if not math.isfinite(value):
                return f'parameter {self.name!r} must be finite, got {value!r}'
            low_ok = self.low is None or (
                value > self.low if self.exclusive_low else value >= self.low
            )
            if not low_ok or (self.high is not None and value > self.high):
                return (
                    f'parameter {self.name!r} = {value!r} is outside the allowed range '
                    f'{self.range_text()}'
                )
        if self.choices is not None and value not in self.choices:
            return f'parameter {self.name!r} = {value!r} is not one of {", ".join(self.choices)}'
        return None

    def range_text(self) -> str:
        lo = '-inf' if self.low is None else f'{self.low:g}'
        hi = 'inf' if self.high is None else f'{self.high:g}'
        return f'{"(" if self.exclusive_low else "["}{lo}, {hi}]'


def _f(name, desc, low=None, high=None, **kw) -> ParamSpec:
    return ParamSpec(name, float, desc, low, high, **kw)


def _i(name, desc, low=None, high=None, **kw) -> ParamSpec:
    return ParamSpec(name, int, desc, low, high, **kw)


def _s(name, desc, choices=None, **kw) -> ParamSpec:
    return ParamSpec(name, str, desc, choices=choices, **kw)


_MAP_FRAME = _s('map_frame', 'frame of the feature grid, costmap and path', read_only=True)
_COST_MIN = _f('cost_min', 'planning cost mapped to OccupancyGrid value 0 [W]', -1e6, 1e6)
_COST_MAX = _f('cost_max', 'planning cost mapped to OccupancyGrid value 100 [W]', -1e6, 1e6)
_K = _i('k', 'prototypes averaged for a prediction', 1, 100)
_GRID = (
    _f('resolution', 'grid cell size [m]', 0.0, 10.0, exclusive_low=True, read_only=True),
    _f(
        'grid_size_x',
        'grid extent along map x [m]',
        0.0,
        2000.0,
        exclusive_low=True,
        read_only=True,
    ),
    _f(
        'grid_size_y',
        'grid extent along map y [m]',
        0.0,
        2000.0,
        exclusive_low=True,
        read_only=True,
    ),
    _f('grid_origin_x', 'map x of the corner of cell (0, 0) [m]', -1e6, 1e6, read_only=True),
    _f('grid_origin_y', 'map y of the corner of cell (0, 0) [m]', -1e6, 1e6, read_only=True),
)
_INPUT_QOS = _s(
    'input_reliability',
    'QoS reliability of the odometry/IMU/battery subscriptions',
    choices=('reliable', 'best_effort'),
    read_only=True,
)
_WINDOW = _f(
    'window_length', 'one gait cycle [s]', 0.0, 3600.0, exclusive_low=True, read_only=True
)

#: Parameter specs per node name.
SPECS: dict[str, tuple[ParamSpec, ...]] = {
    'feature_node': (
        _INPUT_QOS,
        _MAP_FRAME,
        *_GRID,
        _i('min_points', 'points a cell needs before its features are published', 3, 1000000),
        _i('support_radius', "a cell's features use the (2r+1)^2 cells around it", 0, 10),
        _f(
            'max_range',
            'points farther than this from the camera are ignored [m]',
            0.0,
            100.0,
            exclusive_low=True,
        ),
        _f('min_range', 'points closer than this to the camera are invalid [m]', 0.0, 10.0),
        _f('publish_rate', 'rate of /terrain_som/features [Hz]', 0.0, 100.0, exclusive_low=True),
        _i(
            'cloud_queue_depth',
            'clouds kept waiting for the callback (1: newest only)',
            1,
            100,
            read_only=True,
        ),
        _s(
            'cloud_reliability',
            'QoS reliability of the cloud subscription',
            choices=('best_effort', 'reliable'),
            read_only=True,
        ),
        _f(
            'odom_buffer',
            'span of the odometry buffer used to place clouds [s]',
            0.0,
            60.0,
            exclusive_low=True,
        ),
        _f('camera_x', 'base_link -> camera x [m]', -10.0, 10.0),
        _f('camera_y', 'base_link -> camera y [m]', -10.0, 10.0),
        _f('camera_z', 'base_link -> camera z [m]', -10.0, 10.0),
        _f('camera_roll', 'base_link -> camera roll [rad]', -2 * math.pi, 2 * math.pi),
        _f('camera_pitch', 'base_link -> camera pitch [rad]', -2 * math.pi, 2 * math.pi),
        _f('camera_yaw', 'base_link -> camera yaw [rad]', -2 * math.pi, 2 * math.pi),
    ),
    'proprioception_node': (
        _INPUT_QOS,
        _WINDOW,
        _f(
            'max_gap',
            'longest gap allowed in any stream inside a window [s]',
            0.0,
            3600.0,
            exclusive_low=True,
        ),
        _f('min_distance', 'windows travelling less than this are dropped [m]', 0.0, 1000.0),
        _f('max_invalid_fraction', 'share of invalid samples tolerated in a window', 0.0, 1.0),
        _f(
            'stream_timeout',
            'arrival-time silence after which a stream is given up for the open windows [s]',
            0.0,
            3600.0,
            exclusive_low=True,
        ),
    ),
    'learner_node': (
        _INPUT_QOS,
        _MAP_FRAME,
        *_GRID,
        _WINDOW,
        _s('state_dir', 'directory of the trail and the model', read_only=True),
        _i('rows', 'SOM lattice rows', 1, 1000, read_only=True),
        _i('cols', 'SOM lattice columns', 1, 1000, read_only=True),
        _K,
        _f('gain', 'initial neighbourhood gain G0', 0.0, 1e4, exclusive_low=True, read_only=True),
        _f('learning_rate', 'learning rate mu', 0.0, 1.0, exclusive_low=True, read_only=True),
        _f('gain_decay', 'gain decreasing rate alpha', 0.0, 1.0, read_only=True),
        _i('epochs', 'epochs of a full refit', 1, 100000),
        _i('min_samples', 'descriptors needed before the first full refit', 1, 10**9),
        _i('retrain_every', 'new descriptors between full refits', 1, 10**9),
        _i('seed', 'seed of every random choice of the learner', 0, 2**31 - 1, read_only=True),
        _f(
            'footprint_radius',
            'radius of the footprint swept in a gait cycle [m]',
            0.0,
            10.0,
            exclusive_low=True,
        ),
        _i('max_cells_per_cycle', 'cap on descriptors formed from one gait cycle', 1, 100000),
        _f(
            'pairing_wait',
            'longest wait [s] for features or poses before pairing goes on without them',
            0.0,
            3600.0,
            exclusive_low=True,
            read_only=True,
        ),
    ),
    'costmap_node': (
        _MAP_FRAME,
        *_GRID,
        _COST_MIN,
        _COST_MAX,
        _K,
        _f('weight_c1', 'weight of c1 [W] in the planning cost', -1e6, 1e6),
        _f('weight_c2', 'weight of c2 [m/s] in the planning cost', -1e6, 1e6),
        _f('weight_c3', 'weight of c3 [rad^2] in the planning cost', -1e6, 1e6),
        _f('novelty_threshold', 'd_sa distance beyond which a cell is novel; 0 = off', 0.0, 1e9),
        _s(
            'novelty_policy',
            'novel cells become unknown (-1) or cost_max',
            choices=('unknown', 'max'),
        ),
        _f('publish_rate', 'costmap re-prediction rate [Hz]', 0.0, 100.0, exclusive_low=True),
    ),
    'planner_node': (
        _MAP_FRAME,
        _COST_MIN,
        _COST_MAX,
        _s(
            'unknown_policy',
            'unknown cells are impassable or cost cost_max',
            choices=('impassable', 'max'),
        ),
    ),
}


def grid_geometry(p: dict[str, Any]) -> GridGeometry:
    """Return the feature grid / costmap cells that the shared grid parameters describe."""
    return GridGeometry.from_extent(
        p['resolution'],
        (p['grid_size_x'], p['grid_size_y']),
        (p['grid_origin_x'], p['grid_origin_y']),
    )


def config_path() -> Path:
    """Path of the packaged ``terrain_som.yaml`` (ament share dir, install prefix or source)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'config')
    except Exception:  # noqa: BLE001 - not installed through ament: look elsewhere
        pass
    candidates.append(Path(__file__).resolve().parents[2] / 'config')
    candidates.append(Path(sys.prefix) / 'share' / PACKAGE / 'config')
    for c in candidates:
        if (c / 'terrain_som.yaml').is_file():
            return c / 'terrain_som.yaml'
    raise FileNotFoundError('terrain_som.yaml not found in ' + ', '.join(map(str, candidates)))


def load_defaults(node_name: str, path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Default values of ``node_name`` from the params file: ``/**`` merged with its section."""
    with open(path or config_path(), encoding='utf-8') as f:
        doc = yaml.safe_load(f) or {}
    values: dict[str, Any] = {}
    for section in (SHARED, node_name):
        values.update((doc.get(section) or {}).get('ros__parameters') or {})
    wanted = {s.name for s in SPECS[node_name]}
    return {k: v for k, v in values.items() if k in wanted}


def validate(node_name: str, values: dict[str, Any]) -> list[str]:
    """Messages for every value of ``values`` that its spec refuses, plus cross-checks."""
    specs = {s.name: s for s in SPECS[node_name]}
    errors = [m for k, v in values.items() if k in specs and (m := specs[k].check(v))]
    near, far = values.get('min_range'), values.get('max_range')
    if near is not None and far is not None and not errors and not near < far:
        errors.append(
            f'parameters min_range = {near!r} and max_range = {far!r}: '
            'min_range must be smaller than max_range'
        )
    lo, hi = values.get('cost_min'), values.get('cost_max')
    if lo is not None and hi is not None and not errors and not lo < hi:
        errors.append(
            f'parameters cost_min = {lo!r} and cost_max = {hi!r}: '
            'cost_min must be smaller than cost_max'
        )
    return errors


class ParameterValidationError(ValueError):
    """A node was started with a parameter value outside its allowed range."""


def declare_parameters(node, node_name: str) -> dict[str, Any]:
    """Declare ``node_name``'s parameters on ``node``, validate them and return their values.

    Raises ParameterValidationError naming the parameter and its range; installs a
    set-parameters callback that refuses bad run-time changes with the same messages and
    applies accepted ones to the returned dict (the node's ``params``).
    """
    from rcl_interfaces.msg import (
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        SetParametersResult,
    )

    defaults = load_defaults(node_name)
    specs = SPECS[node_name]
    for spec in specs:
        desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
        if spec.type is float and spec.low is not None and spec.high is not None:
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)
            ]
        elif spec.type is int and spec.low is not None and spec.high is not None:
            desc.integer_range = [
                IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)
            ]
        if spec.choices:
            desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
        default = defaults.get(spec.name)
        if default is None:
            raise ParameterValidationError(
                f'parameter {spec.name!r} of {node_name} has no default in {config_path()}'
            )
        if spec.type is float:
            default = float(default)
        # Range checks are ours (clear messages, exclusive bounds), so let rclpy accept
        # any value of the right type here and validate right after.
        desc.floating_point_range = []
        desc.integer_range = []
        node.declare_parameter(spec.name, default, desc)
    values = {s.name: node.get_parameter(s.name).value for s in specs}
    errors = validate(node_name, values)
    if errors:
        raise ParameterValidationError(f'{node_name}: ' + '; '.join(errors))

    def on_set(params) -> SetParametersResult:
        proposed = {s.name: node.get_parameter(s.name).value for s in specs}
        proposed.update({p.name: p.value for p in params})
        errs = validate(node_name, proposed)
        if not errs:  # the node reads its parameters from this dict: keep it current
            values.update((p.name, p.value) for p in params if p.name in values)
        return SetParametersResult(successful=not errs, reason='; '.join(errs))

    node.add_on_set_parameters_callback(on_set)
    return values
