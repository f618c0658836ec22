"""``terrain_som demo --fleet N``: N namespaced suites and one fleet learner on the yard.

The robots of the fleet scenario (:mod:`terrain_som.sim.scenarios.fleet`) walk their own
parts of the one yard; their bags (generated once under ``data/``) are replayed, merged
by stamp, into N suites of the five nodes (namespaces ``/hexapod1`` ...) and the fleet
node, on one LocalBus.  Per robot, its costmap node's prediction from its own model and
from the fleet's last model (the same node, the same features) is scored against Table 1
over interior cells [W] and by the planned path's eq. (4) cost [W m].  docs/design/fleet.md.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.apps.demo import demo_overrides, percent
from terrain_som.core.table1 import TABLE1, TERRAINS
from terrain_som.eval.paths import PathComparison
from terrain_som.eval.truth import TruthGrid
from terrain_som.ros import topics as contract

#: The two models a robot's costmap is predicted from.
MODELS = ('own', 'fleet')


@dataclass
class RobotScore(PathComparison):
    """One robot's costmap under one model: per-terrain c1 [W] and the path's cost [W m]."""

    interior_c1: dict = field(default_factory=dict)  # terrain: (mean predicted c1, cells)
    path_cost_true: float = math.nan  # eq. (4) under the true c1 of the planned path
    optimum_cost_true: float = math.nan

    def error(self, terrain: str) -> float:
        """|predicted - Table 1| c1 [W] over the terrain's interior cells (NaN: unseen)."""
        return abs(self.interior_c1.get(terrain, (math.nan, 0))[0] - TABLE1[terrain].c1)


@dataclass
class FleetResult:
    """Everything ``demo --fleet`` measured, per robot and model."""

    robots: list[str]
    walked: dict[str, set] = field(default_factory=dict)  # robot: terrains it set foot on
    scores: dict[str, dict[str, RobotScore]] = field(default_factory=dict)  # robot: model
    samples: dict[str, int] = field(default_factory=dict)  # robot (and 'fleet'): learned
    bag_time: float = 0.0
    wall_time: float = 0.0
    #: serialized bytes (CDR payloads, no RTPS headers): each robot's samples, the fleet's
    #: model and model_info, the samples_since requests
    traffic: dict = field(default_factory=dict)
    durations: dict = field(default_factory=dict)  # robot: its walk [s]
    #: 1: the suites and the fleet on one LocalBus; N + 1: a process each, over DDS
    processes: int = 1
    #: robot: (samples_since requests it answered, samples it sent again)
    resent: dict = field(default_factory=dict)

    def rate(self, key: str, seconds: float | None = None) -> float:
        """Mean bytes per second of ``key`` over a robot's walk (or ``seconds``)."""
        return self.traffic.get(key, 0) / (seconds or self.durations.get(key) or self.bag_time)


def fleet_bags(data_dir: Path, robots: int, seed: int = 0, duration_s: float | None = None):
    """Return the fleet's bag per robot (``data_dir/fleet-v<SIM>-<routes>-seed<seed>/<robot>``).

    Generated when missing (into a ``.partial`` directory first, then moved into place).
    """
    from terrain_som.ros.simulate import write_fleet_bags
    from terrain_som.sim import SIM_VERSION
    from terrain_som.sim.scenarios.fleet import FLEET_ROBOTS, FLEET_ROUTES_TAG

    tag = f'fleet-v{SIM_VERSION}-{FLEET_ROUTES_TAG}-seed{seed}' + (
        f'-{duration_s:g}s' if duration_s else ''
    )
    where = data_dir / tag
    names = FLEET_ROBOTS[:robots]
    if not all((where / r / 'ground_truth.json').is_file() for r in names):
        tmp = data_dir / (tag + '.partial')
        shutil.rmtree(tmp, ignore_errors=True)
        print(f'generating the fleet bags {where} (once) ...', flush=True)
        write_fleet_bags(tmp, seed, len(FLEET_ROBOTS), duration_s)
        shutil.rmtree(where, ignore_errors=True)
        tmp.rename(where)
    return {r: where / r for r in names}


def resent_counts(learner_node) -> tuple[int, int]:
    """(samples_since requests a learner node answered, samples it sent again)."""
    c = learner_node.counters
    return int(c['samples_since.accepted']), int(c['samples.resent'])


def walked_terrains(truth: dict) -> set:
    """Terrains under the robot's body in any of its gait cycles (ground truth)."""
    return {t for c in truth['cycles'] for t, f in c['fractions'].items() if f > 0}


def score(products, truth: dict, planner_params: dict) -> RobotScore:
    """Score a costmap's products against the truth: interior c1 per terrain, the path."""
    from terrain_som.core.costmap import CostScale
    from terrain_som.core.planner import path_cost, plan

    geometry = products.geometry
    tg = TruthGrid(truth, geometry)
    c1 = products.grid.costs[..., 0]
    out = RobotScore()
    for i, t in enumerate(TERRAINS):
        m = tg.interior(i) & np.isfinite(c1)
        out.interior_c1[t] = (float(np.mean(c1[m])) if m.any() else math.nan, int(m.sum()))
    start = geometry.cell(*truth['demo']['start'])
    goal = geometry.cell(*truth['demo']['goal'])
    true_cost = np.where(np.isnan(tg.c1), np.nanmax(tg.c1), tg.c1)
    out.optimum_cost_true = plan(tg.c1, start, goal, resolution=geometry.resolution).cost
    pp = planner_params
    cost = CostScale(pp['cost_min'], pp['cost_max']).from_occupancy(products.occupancy)
    unknown = 'impassable' if pp['unknown_policy'] == 'impassable' else pp['cost_max']
    res = plan(cost, start, goal, resolution=geometry.resolution, unknown=unknown)
    if res.ok:
        out.path_cost_true = path_cost(true_cost, res.cells, geometry.resolution)
    return out


def robot_suite(
    robot: str,
    bus,
    context,
    state_dir: Path,
    seed: int,
    descriptor: str,
    model_topic: str | None = None,
) -> dict[str, Any]:
    """Make ``robot``'s five nodes in its namespace on ``bus`` ({node name: node}).

    The demo's rates (features 0.5 Hz, costmap 0.2 Hz), its learner refitting inline (the
    refit threads of several learners would fight the replay for the GIL), the costmap on
    ``model_topic`` (default: its own learner's).
    """
    from rclpy.parameter import Parameter

    from terrain_som.ros.compose import node_classes

    over = demo_overrides(state_dir, seed, descriptor)
    if model_topic:
        over['costmap_node']['model_topic'] = model_topic
    suite = {}
    for name, cls in node_classes().items():
        params = [Parameter(k, value=v) for k, v in over.get(name, {}).items()]
        extra = {'refit_inline': True} if name == 'learner_node' else {}
        suite[name] = cls(
            bus=bus,
            context=context,
            namespace='/' + robot,
            parameter_overrides=params,
            **extra,
        )
    return suite


def run_fleet_demo(
    out: Path,
    bags: dict[str, Path],
    seed: int = 0,
    progress: bool = True,
    descriptor: str | None = None,
) -> FleetResult:
    """Replay the robots' ``bags`` into their suites and the fleet node; score, draw."""
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes
    from terrain_som.ros.nodes.fleet_node import FleetNode
    from terrain_som.ros.params import default_descriptor
    from terrain_som.ros.replay.in_process import replay_bags_into_graph

    descriptor = descriptor or default_descriptor()
    robots = list(bags)
    truths = {r: json.loads((bags[r] / 'ground_truth.json').read_text()) for r in robots}
    for state in [out / r / 'state' for r in robots] + [out / 'fleet_state']:
        shutil.rmtree(state, ignore_errors=True)
    context = rclpy.Context()
    rclpy.init(context=context, args=['terrain_som_fleet_demo'])
    bus = LocalBus()
    suites: dict[str, dict[str, Any]] = {}
    nodes: list = []
    result = FleetResult(robots)
    grids: dict[str, tuple] = {}
    try:
        for r in robots:
            suites[r] = robot_suite(r, bus, context, out / r / 'state', seed, descriptor)
            nodes += suites[r].values()
        fleet_params = {
            'robots': ['/' + r for r in robots],
            'state_dir': str(out / 'fleet_state'),
            'descriptor': descriptor,
            'seed': seed,
        }
        fleet = FleetNode(
            bus=bus,
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in fleet_params.items()],
        )
        nodes.append(fleet)
        last: dict[str, Any] = {}
        model = contract.absolute(contract.MODEL, contract.FLEET_NAMESPACE)
        bus.subscribe(model, lambda m: last.__setitem__('model', m))
        bus.subscribe(model + '_info', lambda m: last.__setitem__('info', m))
        _count_traffic(bus, robots, model, result.traffic)
        result.durations = {r: float(truths[r]['duration_s']) for r in robots}
        stats = replay_bags_into_graph([bags[r] for r in robots], bus, progress=progress)
        result.bag_time, result.wall_time = stats.bag_time, stats.wall_time
        fleet.publish_model(force=True)
        result.samples['fleet'] = fleet.fleet.n_samples
        for r in robots:
            suite = suites[r]
            suite['learner_node'].learner.wait_for_refit()
            suite['learner_node'].publish_model()  # the final model, refits included
            result.samples[r] = suite['learner_node'].learner.n_samples
            result.resent[r] = resent_counts(suite['learner_node'])
            cn, pp = suite['costmap_node'], suite['planner_node'].params
            cn.update()
            result.scores[r] = {'own': score(cn.last_products, truths[r], pp)}
            own_grid = cn.last_products
            cn.on_model(last['model'])  # the same node and features, the fleet's model
            cn.on_model_info(last['info'])
            cn.update()
            result.scores[r]['fleet'] = score(cn.last_products, truths[r], pp)
            result.walked[r] = walked_terrains(truths[r])
            grids[r] = (
                own_grid.geometry,
                own_grid.grid.costs[..., 0],
                cn.last_products.grid.costs[..., 0],
            )
        fleet_figure(out / 'fleet_costmaps.png', grids, truths, robots)
    finally:
        destroy_nodes(nodes)
        rclpy.shutdown(context=context)
    return result


def _count_traffic(bus, robots: list[str], model: str, traffic: dict) -> None:
    """Add the serialized size [B] of what crosses between robots and fleet to ``traffic``."""
    from rclpy.serialization import serialize_message

    def counter(key: str):
        def count(msg) -> None:
            traffic[key] = traffic.get(key, 0) + len(serialize_message(msg))

        return count

    for r in robots:
        bus.subscribe(contract.absolute(contract.SAMPLES, '/' + r), counter(r))
    bus.subscribe(model, counter('model'))
    bus.subscribe(model + '_info', counter('model_info'))


def fleet_figure(path: Path, grids: dict, truths: dict, robots: list[str]) -> None:
    """PNG: per robot (rows) the predicted c1 [W] of its own model and of the fleet's.

    ``grids``: robot -> (GridGeometry, own model's c1 (ny, nx) [W], the fleet's).
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(robots), 2, figsize=(10, 3.6 * len(robots)), squeeze=False)
    for row, r in enumerate(robots):
        geo = grids[r][0]
        tg = TruthGrid(truths[r], geo)
        for col, (label, full) in enumerate(zip(MODELS, grids[r][1:])):
            x0, y0 = geo.origin
            c1 = tg.crop(full)
            extent = (
                x0 + tg.cols[0] * geo.resolution,
                x0 + (tg.cols[-1] + 1) * geo.resolution,
                y0 + tg.rows[0] * geo.resolution,
                y0 + (tg.rows[-1] + 1) * geo.resolution,
            )
            ax = axes[row][col]
            im = ax.imshow(c1, origin='lower', extent=extent, vmin=10.0, vmax=14.0, cmap='magma')
            route = np.asarray(truths[r]['route']['waypoints'])
            ax.plot(route[:, 0], route[:, 1], color='cyan', lw=0.8, alpha=0.7)
            ax.set_title(f'{r}: predicted c1 from the {label} model [W]')
            ax.set_xlabel('x [m]')
            ax.set_ylabel('y [m]')
            fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fleet_markdown(res: FleetResult) -> str:
    """Return the summary: per robot and terrain both models' interior c1, then the paths."""
    lines = [
        f'# terrain_som demo --fleet {len(res.robots)}: the simulated yard',
        '',
        '- samples learned: '
        + ', '.join(f'{r} {res.samples[r]}' for r in res.robots)
        + f'; the fleet {res.samples["fleet"]}',
        f'- bag time {res.bag_time:.0f} s of {len(res.robots)} robots replayed in '
        f'{res.wall_time:.1f} s, '
        + (
            'the suites and the fleet on one LocalBus'
            if res.processes == 1
            else f'in {res.processes} processes (a suite each, the fleet), linked over DDS'
        ),
        '',
        'Predicted c1 over interior cells [W] (|error| against Table 1); * = terrain the '
        'robot never walked:',
        '',
        '| robot | terrain | Table 1 c1 [W] | own model | fleet model |',
        '|---|---|---:|---:|---:|',
    ]
    for r in res.robots:
        own, fleet = res.scores[r]['own'], res.scores[r]['fleet']
        for t in sorted(TERRAINS, key=lambda t: -TABLE1[t].c1):
            mark = '' if t in res.walked[r] else ' *'
            cells = [
                f'{s.interior_c1[t][0]:.2f} ({s.error(t):.2f})'
                if s.interior_c1[t][1]
                else 'unseen'
                for s in (own, fleet)
            ]
            lines.append(
                f'| {r} | {TABLE1[t].name}{mark} | {TABLE1[t].c1:.1f} | {cells[0]} | {cells[1]} |'
            )
    # the fleet's model_period runs on its clock: bag time on the bus, wall time over DDS
    model_s = res.bag_time if res.processes == 1 else res.wall_time
    model = res.rate('model', model_s) + res.rate('model_info', model_s)
    lines += [
        '',
        'Traffic between the robots and the fleet (serialized CDR payloads; RTPS, UDP and IP '
        "headers add about 80 B a message); samples per second of the robot's walk, the "
        'fleet model per second of '
        + ('bag time' if res.processes == 1 else "wall time (the fleet's clock)")
        + ':',
        '',
        '| robot | samples sent [B/s] | fleet model received [B/s] | samples_since answered '
        '| samples sent again |',
        '|---|---:|---:|---:|---:|',
    ]
    for r in res.robots:
        asked, again = res.resent.get(r, (0, 0))
        lines.append(f'| {r} | {res.rate(r):.0f} | {model:.0f} | {asked} | {again} |')
    lines += [
        '',
        '| robot | path Delta, own model [%] | path Delta, fleet model [%] |',
        '|---|---:|---:|',
    ]
    for r in res.robots:
        own, fleet = res.scores[r]['own'], res.scores[r]['fleet']
        lines.append(f'| {r} | {percent(own.delta_percent)} | {percent(fleet.delta_percent)} |')
    lines.append('')
    return '\n'.join(lines)
