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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from terrain_som.core.attitude import ORIENTATION_SOURCES
from terrain_som.core.descriptor import PROFILES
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


def _positive(name, desc, high, **kw) -> ParamSpec:
    """Return the spec of a float parameter in (0, high]."""
    return _f(name, desc, 0.0, high, exclusive_low=True, **kw)


def _i(name, desc, low=None, high=None, **kw) -> ParamSpec:
    return ParamSpec(name, int, desc, low, high, **kw)


def _s(name, desc, choices=None, **kw) -> ParamSpec:
    return ParamSpec(name, str, desc, choices=choices, **kw)


_MAP_FRAME = _s('map_frame', 'frame of the feature grid, costmap and path', read_only=True)
_COST_MIN = _f('cost_min', 'planning cost mapped to OccupancyGrid value 0 [W]', -1e6, 1e6)
_COST_MAX = _f(
    'cost_max', 'planning cost mapped to OccupancyGrid value occupancy_max [W]', -1e6, 1e6
)
_OCC_MAX = _i(
    'occupancy_max',
    'OccupancyGrid value of cost_max; walkable cells get 0..this, 100 means impassable',
    1,
    99,
)
_K = _i('k', 'prototypes averaged for a prediction', 1, 100)
_GRID = (
    _positive('resolution', 'grid cell size [m]', 10.0, read_only=True),
    _positive('grid_size_x', 'grid extent along map x [m]', 2000.0, read_only=True),
    _positive('grid_size_y', 'grid extent along map y [m]', 2000.0, read_only=True),
    _f('grid_origin_x', 'map x of the corner of cell (0, 0) [m]', -1e6, 1e6, read_only=True),
    _f('grid_origin_y', 'map y of the corner of cell (0, 0) [m]', -1e6, 1e6, read_only=True),
    ParamSpec(
        'rolling_window',
        bool,
        'the grid follows the robot (re-centres by whole cells near its edge)',
        read_only=True,
    ),
    _f(
        'recentre_margin',
        'robot-to-edge distance at which the rolling grid re-centres [m]',
        0.0,
        1000.0,
        read_only=True,
    ),
)
_DESCRIPTOR = _s(
    'descriptor',
    'descriptor profile: paper (d_sa, raw) or extended (+ L*, roughness, inclination, '
    'scaled); the feature, learner and costmap nodes must agree',
    choices=tuple(PROFILES),
    read_only=True,
)
_INPUT_QOS = _s(
    'input_reliability',
    'QoS reliability of the driver-stream subscriptions (odometry, IMU, battery): auto '
    'adapts to the publishers (reliable when all offer it), or force reliable / best_effort',
    choices=('auto', 'reliable', 'best_effort'),
    read_only=True,
)
_AUTOSTART = ParamSpec(
    'autostart',
    bool,
    'configure and activate at start (false: wait for a lifecycle manager)',
    read_only=True,
)
_BASE_FRAME = _s(
    'base_frame', "the robot's body frame (child frame of the odometry)", read_only=True
)
_ODOM_FRAME = _s('odom_frame', 'the frame of the odometry poses (header.frame_id)', read_only=True)
_WINDOW = _positive('window_length', 'one gait cycle [s]', 3600.0, read_only=True)

#: The first parameters of the nodes that map cells (feature_node, learner_node).
_MAPPING = (_AUTOSTART, _DESCRIPTOR, _INPUT_QOS, _MAP_FRAME, _BASE_FRAME, _ODOM_FRAME, *_GRID)

#: The SOM's and the refit schedule's (core.som.settings.SomSettings, by name).
_SOM = (
    _i('rows', 'SOM lattice rows', 1, 1000, read_only=True),
    _i('cols', 'SOM lattice columns', 1, 1000, read_only=True),
    _positive('gain', 'initial neighbourhood gain G0', 1e4, read_only=True),
    _positive('learning_rate', 'learning rate mu', 1.0, read_only=True),
    _f('gain_decay', 'gain decreasing rate alpha', 0.0, 1.0, read_only=True),
    _i('epochs', 'epochs of a full refit', 1, 100000, read_only=True),
    _i(
        'min_samples',
        'descriptors needed before the first full refit',
        1,
        10**9,
        read_only=True,
    ),
    _i('retrain_every', 'new descriptors between full refits', 1, 10**9, read_only=True),
    _i('seed', 'seed of every random choice of the learner', 0, 2**31 - 1, read_only=True),
)

#: Parameter specs per node name.
SPECS: dict[str, tuple[ParamSpec, ...]] = {
    'feature_node': (
        *_MAPPING,
        _i('min_points', 'points a cell needs before its features are published', 3, 1000000),
        _i('support_radius', "a cell's features use the (2r+1)^2 cells around it", 0, 10),
        _positive('max_range', 'points farther than this from the camera are ignored [m]', 100.0),
        _f('min_range', 'points closer than this to the camera are invalid [m]', 0.0, 10.0),
        _positive('publish_rate', 'rate of /terrain_som/features [Hz]', 100.0),
        _i(
            'cloud_queue_depth',
            'clouds kept waiting for the callback (1: the newest only; a busy node loses '
            'the others)',
            1,
            100,
            read_only=True,
        ),
        _f(
            'integrate_rate',
            'most clouds integrated per second, chosen by stamp (0: as many as it keeps up '
            'with) [Hz]',
            0.0,
            1000.0,
        ),
        _s(
            'cloud_reliability',
            'QoS reliability of the cloud subscription: auto adapts to the camera driver',
            choices=('auto', 'best_effort', 'reliable'),
            read_only=True,
        ),
        _positive('odom_buffer', 'span of the odometry buffer used to place clouds [s]', 60.0),
        _f('camera_x', 'base_link -> camera x [m]', -10.0, 10.0),
        _f('camera_y', 'base_link -> camera y [m]', -10.0, 10.0),
        _f('camera_z', 'base_link -> camera z [m]', -10.0, 10.0),
        _f('camera_roll', 'base_link -> camera roll [rad]', -2 * math.pi, 2 * math.pi),
        _f('camera_pitch', 'base_link -> camera pitch [rad]', -2 * math.pi, 2 * math.pi),
        _f('camera_yaw', 'base_link -> camera yaw [rad]', -2 * math.pi, 2 * math.pi),
    ),
    'proprioception_node': (
        _AUTOSTART,
        _INPUT_QOS,
        _BASE_FRAME,
        _ODOM_FRAME,
        _WINDOW,
        _positive('max_gap', 'longest gap allowed in any stream inside a window [s]', 3600.0),
        _f('min_distance', 'windows travelling less than this are dropped [m]', 0.0, 1000.0),
        _f('max_invalid_fraction', 'share of invalid samples tolerated in a window', 0.0, 1.0),
        _positive(
            'stream_timeout',
            'arrival-time silence after which a stream is given up for the open windows [s]',
            3600.0,
        ),
        _s(
            'imu_orientation',
            "where the roll of an Imu comes from: auto = the message's orientation when it "
            'has one (orientation_covariance[0] != -1 and a non-zero quaternion), else '
            'estimated from gyro + accelerometer; message = always the orientation; '
            'estimate = always the gyro + accelerometer filter',
            choices=ORIENTATION_SOURCES,
            read_only=True,
        ),
        _positive(
            'attitude_gain',
            'gain of the gyro + accelerometer attitude filter (higher follows the '
            'accelerometer, and its vibration, more closely; see docs/raw_imu.md)',
            100.0,
            read_only=True,
        ),
    ),
    'learner_node': (
        *_MAPPING,
        _WINDOW,
        _s('state_dir', 'directory of the trail and the model', read_only=True),
        *_SOM,
        _K,
        _positive('footprint_radius', 'radius of the footprint swept in a gait cycle [m]', 10.0),
        _i('max_cells_per_cycle', 'cap on descriptors formed from one gait cycle', 1, 100000),
        _positive(
            'pairing_wait',
            'longest wait [s] for features or poses before pairing goes on without them',
            3600.0,
        ),
        ParamSpec(
            'features_by_stamp',
            bool,
            'features apply to the poses stamped after them (independent of the delivery '
            'order) instead of from their arrival on',
            read_only=True,
        ),
    ),
    'costmap_node': (
        _AUTOSTART,
        _DESCRIPTOR,
        _MAP_FRAME,
        _BASE_FRAME,
        _ODOM_FRAME,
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
            'novel cells become unknown (-1), cost_max (walkable) or lethal (100, impassable)',
            choices=('unknown', 'max', 'lethal'),
        ),
        _f(
            'lethal_cost',
            'planning cost at or above which a cell is impassable (100) [W]; 0 = off',
            0.0,
            1e6,
        ),
        _i(
            'smoothing_radius',
            'each predicted cost is the median over the predicted cells within this many '
            'cells (0 = off)',
            0,
            10,
        ),
        _OCC_MAX,
        _INPUT_QOS,
        _positive('publish_rate', 'costmap re-prediction rate [Hz]', 100.0),
        _s(
            'model_topic',
            'the model to predict with, its model_info beside it (<model_topic>_info): this '
            "robot's learner (terrain_som/model) or the fleet's (/fleet/terrain_som/model)",
            read_only=True,
        ),
    ),
    'fleet_node': (
        _AUTOSTART,
        _DESCRIPTOR,
        _MAP_FRAME,
        ParamSpec(
            'robots',
            list,
            'namespaces of the robots whose samples the fleet learns (/hexapod1 ...)',
            read_only=True,
        ),
        _s('state_dir', "directory of the fleet's trail (one file per robot)", read_only=True),
        _f('model_period', 'least time between two fleet models [s] (0: each change)', 0, 3600),
        *_SOM,
    ),
    'planner_node': (
        _AUTOSTART,
        _INPUT_QOS,
        _MAP_FRAME,
        _BASE_FRAME,
        _ODOM_FRAME,
        _COST_MIN,
        _COST_MAX,
        _OCC_MAX,
        _s(
            'unknown_policy',
            'unknown cells are impassable or cost cost_max',
            choices=('impassable', 'max'),
        ),
    ),
}


def grid_geometry(p: dict[str, Any]) -> GridGeometry:
    """Return the initial feature grid / costmap cells that the shared grid parameters describe."""
    return GridGeometry.from_extent(
        p['resolution'],
        (p['grid_size_x'], p['grid_size_y']),
        (p['grid_origin_x'], p['grid_origin_y']),
    )


def recentre_margin(p: dict[str, Any]) -> float | None:
    """Re-centring margin [m] of the rolling grid, or None for a fixed grid."""
    return float(p['recentre_margin']) if p['rolling_window'] else None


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


def shared_defaults(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Return the ``/**`` section of the params file (shared by the nodes declaring them)."""
    with open(path or config_path(), encoding='utf-8') as f:
        doc = yaml.safe_load(f) or {}
    return dict((doc.get(SHARED) or {}).get('ros__parameters') or {})


def default_descriptor() -> str:
    """Return the nodes' default descriptor profile (``descriptor`` in the params file)."""
    return str(shared_defaults()['descriptor'])


def node_section(node_name: str) -> str:
    """Key of a node's section in a params file that applies under any namespace."""
    return f'{SHARED}/{node_name}'


def load_defaults(node_name: str, path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Default values of ``node_name`` from the params file: ``/**`` merged with its section.

    The node's section is ``/**/<node_name>`` (any namespace) or ``<node_name>``.
    """
    with open(path or config_path(), encoding='utf-8') as f:
        doc = yaml.safe_load(f) or {}
    values: dict[str, Any] = {}
    for section in (SHARED, node_name, node_section(node_name)):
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
    errors += _robots_errors(values.get('robots'))
    if values.get('model_topic', 'x').strip('/') == '':
        errors.append("parameter 'model_topic' must name a topic")
    margin = values.get('recentre_margin')
    if margin is not None and values.get('rolling_window') and not errors:
        sizes = (values.get('grid_size_x'), values.get('grid_size_y'), values.get('resolution'))
        if None not in sizes:
            half = min(sizes[0], sizes[1]) / 2.0 - sizes[2]
            if not margin < half:
                errors.append(
                    f'parameter recentre_margin = {margin!r} must be smaller than half the '
                    f'grid extent minus one cell ({half:g} m)'
                )
    return errors


def _robots_errors(robots: Any) -> list[str]:
    """Messages for a ``robots`` list that is empty, repeats or holds a non-namespace."""
    from terrain_som.core.learning.fleet import trail_file_name

    if robots is None:
        return []
    if not robots or not all(isinstance(r, str) for r in robots):
        return [f"parameter 'robots' must be a non-empty list of namespaces, got {robots!r}"]
    names = ['/' + r.strip('/') for r in robots]
    if len(set(names)) != len(names):
        return [f"parameter 'robots' names a robot twice: {list(robots)}"]
    errors = []
    for r in robots:
        try:
            trail_file_name(r)
        except ValueError as exc:
            errors.append(f"parameter 'robots': {exc}")
    return errors


class ParameterValidationError(ValueError):
    """A node was started with a parameter value outside its allowed range."""


#: Parameters rclpy declares on every node itself (never reported as unknown).
ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def known_names() -> set[str]:
    """Every parameter name of every terrain_som node (the shared /** section holds some)."""
    return {spec.name for specs in SPECS.values() for spec in specs}


def spec_of(node_name: str, name: str) -> ParamSpec:
    """Return the spec of parameter ``name`` of ``node_name`` (KeyError if it has none)."""
    return {s.name: s for s in SPECS[node_name]}[name]


def _descriptor(spec: ParamSpec):
    """ParameterDescriptor with the spec's range (``ros2 param describe`` shows it)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.type is float and spec.low is not None and spec.high is not None:
        desc.floating_point_range = [
            FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)
        ]
    elif spec.type is int and spec.low is not None and spec.high is not None:
        desc.integer_range = [
            IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)
        ]
    notes = []
    if spec.exclusive_low:
        notes.append(f'must be > {spec.low:g}')
    if spec.choices:
        notes.append('one of: ' + ', '.join(spec.choices))
    desc.additional_constraints = '; '.join(notes)
    return desc


def declare_spec(node, spec: ParamSpec, default: Any) -> Any:
    """Declare one parameter; an integer given for a float one is taken as that float.

    Out-of-range or mistyped values raise ParameterValidationError naming the parameter.
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    try:
        return node.declare_parameter(spec.name, default, _descriptor(spec)).value
    except InvalidParameterValueException:
        raw = _raw_override(node, spec.name)
        raise ParameterValidationError(
            spec.check(raw) or f'parameter {spec.name!r} = {raw!r} is outside {spec.range_text()}'
        ) from None
    except InvalidParameterTypeException:
        raw = _raw_override(node, spec.name)
        if spec.type is float and isinstance(raw, int) and not isinstance(raw, bool):
            problem = spec.check(float(raw))
            if problem:
                raise ParameterValidationError(problem) from None
            return node.declare_parameter(
                spec.name, float(raw), _descriptor(spec), ignore_override=True
            ).value
        raise ParameterValidationError(
            spec.check(raw) or f'parameter {spec.name!r} has the wrong type: {raw!r}'
        ) from None


def _raw_override(node, name: str) -> Any:
    """Return the value given for ``name`` (command line, params file), of any type."""
    from rcl_interfaces.msg import ParameterDescriptor

    value = node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True)).value
    node.undeclare_parameter(name)
    return value


def unknown_overrides(node, node_name: str) -> list[str]:
    """Names given to ``node`` (params file, -p) that no terrain_som node has: typos.

    Parameters of the shared ``/**`` section that other nodes use are not reported.
    """
    # rclpy has no public accessor for the names given to a node: Node keeps them in
    # _parameter_overrides only (automatically_declare_parameters_from_overrides would
    # declare the typos too, before declare_parameters sets the descriptors)
    given = set(getattr(node, '_parameter_overrides', {}))
    ours = known_names() | set(ROS_PARAMETERS)
    return sorted(n for n in given if n not in ours and not n.startswith('qos_overrides.'))


def declare_parameters(
    node, node_name: str, on_change: Callable[[dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Declare ``node_name``'s parameters on ``node``, validate them and return their values.

    Ranges are in the descriptors (``ros2 param describe`` shows them); an integer given
    for a float parameter is taken as that float, at start and at run time; a bad value
    raises ParameterValidationError naming the parameter and its range.  Run-time changes
    are validated the same way, applied to the returned dict (the node's ``params``) and
    passed to ``on_change({name: value})`` so that the node applies them at once; read-only
    parameters are refused by rclpy.
    """
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.parameter import Parameter

    defaults = load_defaults(node_name)
    specs = {spec.name: spec for spec in SPECS[node_name]}
    values: dict[str, Any] = {}
    for spec in specs.values():
        default = defaults.get(spec.name)
        if default is None:
            raise ParameterValidationError(
                f'parameter {spec.name!r} of {node_name} has no default in {config_path()}'
            )
        if node.has_parameter(spec.name):
            values[spec.name] = node.get_parameter(spec.name).value  # declared before
            continue
        try:
            values[spec.name] = declare_spec(
                node, spec, float(default) if spec.type is float else default
            )
        except ParameterValidationError as exc:
            raise ParameterValidationError(f'{node_name}: {exc}') from None
    errors = validate(node_name, values)
    if errors:
        raise ParameterValidationError(f'{node_name}: ' + '; '.join(errors))

    def to_float(params: list) -> list:
        return [
            Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            if p.name in specs
            and specs[p.name].type is float
            and p.type_ == Parameter.Type.INTEGER
            else p
            for p in params
        ]

    def on_set(params) -> SetParametersResult:
        proposed = dict(values)
        proposed.update({p.name: p.value for p in params if p.name in specs})
        errs = validate(node_name, proposed)
        return SetParametersResult(successful=not errs, reason='; '.join(errs))

    def after_set(params) -> None:
        changed = {p.name: p.value for p in params if p.name in values}
        values.update(changed)
        if changed and on_change is not None:
            on_change(changed)

    node.add_pre_set_parameters_callback(to_float)
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(after_set)
    return values
