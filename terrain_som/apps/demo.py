"""The demo's mission: replay a simulator bag into the composed nodes, score, draw.

``run_demo`` replays one bag (the cached yard, :func:`yard_bag`, or any simulator bag
with its ``ground_truth.json``) into the five nodes on a ``LocalBus`` with a goal across
the world, scores the costmap and paths against the truth (costs in W, path costs in
W m, map frame) and writes the pictures; :func:`summary_markdown` writes the summary.
Command line: :mod:`terrain_som.cli.demo`; outputs and numbers: docs/design/demo.md.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.core.table1 import TABLE1, TERRAINS
from terrain_som.eval.paths import PathComparison
from terrain_som.eval.truth import TruthGrid
from terrain_som.ros import topics as contract

DATA_DIR = Path('data')


def _bag_slot(data_dir: Path, seed: int, duration_s: float | None) -> tuple[Path, Path | None]:
    """Return the cached yard bag's path and None, or (missing, outdated) it and a temp path."""
    from terrain_som.sim import SIM_VERSION

    tag = f'yard-v{SIM_VERSION}-seed{seed}' + (f'-{duration_s:g}s' if duration_s else '')
    bag = data_dir / tag
    if (bag / 'ground_truth.json').is_file() and (bag / 'metadata.yaml').is_file():
        return bag, None
    if bag.exists():
        shutil.rmtree(bag)
    data_dir.mkdir(parents=True, exist_ok=True)
    print(f'generating the simulated yard bag {bag} (once) ...', flush=True)
    tmp = data_dir / (tag + '.partial')
    if tmp.exists():
        shutil.rmtree(tmp)
    return bag, tmp


def _generated(bag: Path, tmp: Path, summary: dict) -> None:
    tmp.rename(bag)
    print(
        f'  {summary["size_bytes"] / 1e6:.0f} MB, {summary["duration_s"]:.0f} s of bag time, '
        f'generated in {summary["seconds"]:.0f} s',
        flush=True,
    )


def yard_bag(data_dir: Path, seed: int = 0, duration_s: float | None = None) -> Path:
    """Path of the cached yard bag for ``seed``; generated when missing or outdated."""
    from terrain_som.ros.simulate import write_yard_bag

    bag, tmp = _bag_slot(data_dir, seed, duration_s)
    if tmp is not None:
        _generated(bag, tmp, write_yard_bag(tmp, seed=seed, duration_s=duration_s, progress=True))
    return bag


#: The node the demo's simulator process runs itself (on the other core): it takes the
#: 100 Hz IMU and the battery, which no other node reads (docs/design/demo.md).
REMOTE_NODE = 'proprioception_node'


class StreamedYard:
    """The yard's records streamed from a simulator process (writing the bag if missing).

    ``truth`` (the ground truth), ``duration_s`` [s]; :meth:`records` in bag order, the
    :data:`REMOTE_NODE` run by the child (:attr:`registration`, see
    :mod:`terrain_som.ros.replay.split`); :meth:`finish` waits for the child and moves a
    written bag into place.
    """

    def __init__(
        self,
        bag: Path,
        tmp: Path | None,
        seed: int,
        duration_s: float | None,
        remote_params: dict | None = None,
    ) -> None:
        from terrain_som.ros.simulate import YardStream

        self.bag, self.tmp = bag, tmp
        self.stream = YardStream(tmp, seed, duration_s, REMOTE_NODE, remote_params)
        self.remote = REMOTE_NODE

    @property
    def truth(self) -> dict:
        return self.stream.truth  # (the child starts while this process imports the nodes)

    @property
    def duration_s(self) -> float:
        return self.stream.duration_s

    @property
    def registration(self):
        return self.stream.registration

    def records(self, whole, on_events):
        """Start the child (``whole``: topics this process takes whole); yield its records."""
        self.stream.start(whole)
        return self.stream.records(on_events)

    def finish(self) -> None:
        summary = self.stream.finish()
        if self.tmp is not None:
            _generated(self.bag, self.tmp, summary)


def yard_source(
    data_dir: Path,
    seed: int = 0,
    duration_s: float | None = None,
    remote_params: dict | None = None,
) -> tuple[Path, StreamedYard]:
    """Return the yard bag's path and the :class:`StreamedYard` of its records.

    The simulator is deterministic, so its records equal a replay of the cached bag
    (test/test_sim_stream.py); the bag is written the first time (or when outdated).
    """
    bag, tmp = _bag_slot(data_dir, seed, duration_s)
    return bag, StreamedYard(bag, tmp, seed, duration_s, remote_params)


@dataclass
class DemoResult(PathComparison):
    """Everything the demo measured (numbers in SI units)."""

    scenario: str = 'yard'  # the bag's simulated world (ground_truth.json)
    samples: int = 0
    cycles: int = 0
    bag_time: float = 0.0
    wall_time: float = 0.0
    waited_s: float | None = None  # of wall_time, waiting for the simulator process [s]
    curve: list = field(default_factory=list)  # (bag t [s], samples, quantization error)
    per_terrain: dict = field(default_factory=dict)  # terrain: (mean predicted c1 [W], cells)
    #: terrain: standard deviation of the predicted c1 over its seen cells [W] (spread)
    per_terrain_sd: dict = field(default_factory=dict)
    #: terrain: (mean predicted c1 [W], cells) over its interior cells only (the cells
    #: whose 3 x 3 neighbourhood is all that terrain: a boundary cell holds two surfaces,
    #: e.g. the slope's top and its side wall, and has no single true cost)
    per_terrain_interior: dict = field(default_factory=dict)
    path_cost_true: float = float('nan')
    #: the same, for the path planned with a batch model of the final trail
    batch_path_cost_true: float = float('nan')
    optimum_cost_true: float = float('nan')
    path_cells: int = 0
    hard_cells_on_path: int = 0
    hard_cells_on_straight: int = 0
    clusters: int = 0
    #: cells of the final costmap published 100 (impassable; none: the yard is walkable)
    lethal_cells: int = -1
    #: per refit point, the last terrain-type map's dominant type per terrain:
    #: [(refit point, {terrain: (type number, share of its seen cells, cells)})]
    types_by_refit: list = field(default_factory=list)


def _batch_path_cost(nodes: dict, start, goal, true_cost: np.ndarray) -> float:
    """Return the true eq. (4) cost [W m] of the path planned with a batch model of the trail.

    One fit of a fresh SOM (the learner's hyper-parameters and engine, seed 0) on the whole
    trail, then the costmap node's own prediction (its TerrainMap and settings, smoothing
    included), the planner's reading of the occupancy values and its unknown policy: the
    online model's path is scored the same way.
    Run after the results are taken: it leaves the batch model in the costmap core.
    """
    from terrain_som.core.costmap import CostScale
    from terrain_som.core.learning.schedule import default_som_class
    from terrain_som.core.planner import path_cost, plan

    ln, cn, pn = nodes['learner_node'], nodes['costmap_node'], nodes['planner_node']
    prof = ln.learner.profile
    _, T = ln.learner.trail()
    s = ln.learner.settings
    batch = s.new_som(default_som_class(prof), prof.dim, 0).fit(T, epochs=s.epochs)
    protos = batch.raw_prototypes
    tmap = cn.map
    tmap.observe_model(protos.reshape(s.rows, s.cols, prof.dim), checksum=-1)
    scaler = batch.scaler_
    if scaler is not None:
        tmap.observe_model_info({'checksum': -1, 'scaler': scaler.to_dict()})
    products = tmap.update()
    pp = pn.params
    cost = CostScale(pp['cost_min'], pp['cost_max']).from_occupancy(products.occupancy)
    unknown = 'impassable' if pp['unknown_policy'] == 'impassable' else pp['cost_max']
    res = plan(cost, start, goal, resolution=products.geometry.resolution, unknown=unknown)
    if not res.ok:
        return math.nan
    return path_cost(true_cost, res.cells, products.geometry.resolution)


def _save_prediction(path: Path, tmap, grid, tg: TruthGrid, start, goal) -> None:
    """Save the final prediction for analysis (``prediction.npz`` of the demo's output).

    ``predicted_c1`` (ny, nx) [W] (NaN unseen), ``features`` (ny, nx, n) in the profile's
    units, ``labels`` (ny, nx) index into TERRAINS (-1 outside the yard), ``true_c1``
    (ny, nx) [W], ``fields``, the demo's ``start`` and ``goal`` cells (row, col) and the
    cell size ``resolution`` [m].
    """
    np.savez_compressed(
        path,
        predicted_c1=grid.costs[..., 0],
        features=tmap.feature_image(),
        labels=tg.labels,
        true_c1=tg.c1,
        fields=np.array(tmap.profile.feature_fields),
        start=np.array(start),
        goal=np.array(goal),
        resolution=tmap.geometry.resolution,
    )


def demo_overrides(state_dir: Path, seed: int, descriptor: str) -> dict[str, dict[str, Any]]:
    """Return the demo's node parameters {node name: {parameter: value}}.

    The learner's state and seed, the descriptor profile of the nodes that have one, the
    feature (0.5 Hz) and costmap (0.2 Hz) output rates.
    """
    return {
        'learner_node': {'state_dir': str(state_dir), 'seed': seed, 'descriptor': descriptor},
        'feature_node': {'publish_rate': 0.5, 'descriptor': descriptor},
        'costmap_node': {'publish_rate': 0.2, 'descriptor': descriptor},
    }


def run_demo(
    out: Path,
    bag: Path,
    seed: int = 0,
    progress: bool = True,
    descriptor: str | None = None,
    params: dict[str, dict[str, Any]] | None = None,
    writing: StreamedYard | None = None,
) -> DemoResult:
    """Replay ``bag`` into the composed nodes and evaluate against its ground truth.

    ``writing``: the yard streamed from the simulator (the same messages, in the same
    order, as a replay of the bag), its :data:`REMOTE_NODE` run by the simulator process.

    ``descriptor`` is the descriptor profile of the feature, learner and costmap nodes
    (None: the nodes' default,
    :func:`terrain_som.ros.params.default_descriptor`); ``params`` {node name:
    {parameter: value}} overrides further parameters.
    """
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter

    from terrain_som.core.planner import path_cost, plan
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes, node_classes
    from terrain_som.ros.params import default_descriptor
    from terrain_som.ros.replay.in_process import replay_into_graph, replay_records_into_graph
    from terrain_som.ros.replay.split import StandIn

    descriptor = descriptor or default_descriptor()
    classes = node_classes()  # imports the nodes (while a simulator process starts)
    if writing is not None:
        truth = writing.truth
    else:
        truth = json.loads((bag / 'ground_truth.json').read_text())
    state = out / 'state'
    if state.exists():
        shutil.rmtree(state)
    overrides = demo_overrides(state, seed, descriptor)
    for node, values in (params or {}).items():
        overrides.setdefault(node, {}).update(values)
    context = rclpy.Context()
    rclpy.init(context=context, args=['terrain_som_demo'])
    bus = LocalBus()
    nodes = {}
    result = DemoResult(scenario=str(truth.get('scenario', 'yard')))
    try:
        stand_in = None
        for name, cls in classes.items():
            if writing is not None and name == writing.remote:
                stand_in = StandIn(bus, writing.registration)  # the child runs it
                continue
            params = [Parameter(k, value=v) for k, v in overrides.get(name, {}).items()]
            nodes[name] = cls(bus=bus, context=context, parameter_overrides=params)
        learner = nodes['learner_node'].learner
        geometry = nodes['costmap_node'].geometry
        goal = PoseStamped()
        goal.header.frame_id = nodes['planner_node'].params['map_frame']
        goal.pose.position.x, goal.pose.position.y = truth['demo']['goal']
        goal.pose.orientation.w = 1.0
        sent = {'goal': False}

        def on_message(topic, msg, t):
            if topic == contract.absolute(contract.ODOM) and not sent['goal']:
                bus.dispatch(contract.GOAL, goal)  # the operator's goal, once odometry runs
                sent['goal'] = True

        def on_cycle(msg):
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            result.cycles += 1
            result.curve.append((t, learner.n_samples, learner.quantization_error(window=500)))

        refit = {'point': 0}
        tg = TruthGrid(truth, geometry)

        def on_info(msg):
            refit['point'] = json.loads(msg.data)['refit_point']

        def on_types(msg):
            from terrain_som.ros.conversions import occupancy_grid_to_array

            summary = dominant_types(occupancy_grid_to_array(msg), tg.labels)
            if result.types_by_refit and result.types_by_refit[-1][0] == refit['point']:
                result.types_by_refit[-1] = (refit['point'], summary)
            else:
                result.types_by_refit.append((refit['point'], summary))

        bus.subscribe(contract.GAIT_COSTS, on_cycle)
        bus.subscribe(contract.MODEL_INFO, on_info)
        bus.subscribe(contract.TERRAIN_TYPES, on_types)
        if writing is not None:
            records = writing.records(stand_in.shared_topics(), stand_in.add)
            waited = writing.stream.waited_s
            stats = replay_records_into_graph(
                records, bus, writing.duration_s, on_message, progress, stand_in
            )
            result.waited_s = writing.stream.waited_s - waited
        else:
            stats = replay_into_graph(str(bag), bus, on_message=on_message, progress=progress)
        learner.wait_for_refit()
        nodes['learner_node'].publish_model()  # the final model, refits included
        nodes['costmap_node'].update()
        # the robot's pose when the goal is planned: the demo start, as an operator would
        start = geometry.cell(*truth['demo']['start'])
        planner = nodes['planner_node']
        planner.start_xy = tuple(truth['demo']['start'])
        planner.replan()
        result.samples = learner.n_samples
        result.bag_time, result.wall_time = stats.bag_time, stats.wall_time
        grid = nodes['costmap_node'].last_grid
        products = nodes['costmap_node'].last_products
        result.lethal_cells = int((products.occupancy == 100).sum())
        for i, t in enumerate(TERRAINS):
            m = (tg.labels == i) & np.isfinite(grid.costs[..., 0])
            result.per_terrain[t] = (
                float(np.mean(grid.costs[..., 0][m])) if m.any() else float('nan'),
                int(m.sum()),
            )
            result.per_terrain_sd[t] = (
                float(np.std(grid.costs[..., 0][m])) if m.any() else math.nan
            )
            m &= tg.interior(i)
            result.per_terrain_interior[t] = (
                float(np.mean(grid.costs[..., 0][m])) if m.any() else float('nan'),
                int(m.sum()),
            )
        goal_cell = geometry.cell(*truth['demo']['goal'])
        _save_prediction(
            out / 'prediction.npz', nodes['costmap_node'].map, grid, tg, start, goal_cell
        )
        true_plan = plan(tg.c1, start, goal_cell, resolution=geometry.resolution)
        res = planner.last_result
        result.optimum_cost_true = true_plan.cost
        if res is not None and res.ok:
            unknown = np.where(np.isnan(tg.c1), np.nanmax(tg.c1), tg.c1)
            result.path_cost_true = path_cost(unknown, res.cells, geometry.resolution)
            result.path_cells = len(res.cells)
            hard = np.isin(
                tg.labels, [TERRAINS.index(h) for h in ('black_fabric_floor', 'wooden_slope')]
            )
            result.hard_cells_on_path = int(hard[res.cells[:, 0], res.cells[:, 1]].sum())
            straight = np.linspace(start, goal_cell, 400).round().astype(int)
            result.hard_cells_on_straight = int(hard[straight[:, 0], straight[:, 1]].sum())
            result.batch_path_cost_true = _batch_path_cost(nodes, start, goal_cell, unknown)
        from terrain_som.apps.demo_figures import (
            costmap_figure,
            learning_figure,
            terrain_types_figure,
            umatrix_figure,
        )

        costmap_figure(out / 'costmap.png', grid, tg, geometry, res, true_plan, truth)
        terrain_types_figure(out / 'terrain_types.png', products, tg, geometry, truth)
        result.clusters = umatrix_figure(
            out / 'umatrix.png', learner.model, seed=seed, types=learner.terrain_types
        )
        learning_figure(out / 'learning.png', result.curve)
    finally:
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)
    return result


def dominant_types(types: np.ndarray, labels: np.ndarray) -> dict:
    """{terrain: (most frequent type number, its share of the seen cells, seen cells)}."""
    out = {}
    for i, t in enumerate(TERRAINS):
        v = types[(labels == i) & (types >= 0)]
        if v.size:
            numbers, counts = np.unique(v, return_counts=True)
            k = int(np.argmax(counts))
            out[t] = (int(numbers[k]), float(counts[k] / v.size), int(v.size))
    return out


def percent(v: float) -> str:
    """Format a percentage with 2 decimals; a rounding residue shows as 0.00, not -0.00."""
    return f'{0.0 if abs(v) < 5e-3 else v:.2f}'  # (NaN: no path, stays nan)


def summary_markdown(r: DemoResult) -> str:
    """Write the demo's summary as Markdown (also printed)."""
    lines = [
        f'# terrain_som demo: the simulated {r.scenario}',
        '',
        f'- gait cycles: {r.cycles}; training descriptors learned: {r.samples}',
        f'- bag time {r.bag_time:.0f} s replayed in {r.wall_time:.1f} s '
        f'({r.bag_time / max(r.wall_time, 1e-9):.1f}x real time'
        + (')' if r.waited_s is None else f'; {r.waited_s:.1f} s waiting for the simulator)'),
        f'- terrain types identified on the SOM prototypes (k-means + Davies-Bouldin): '
        f'{r.clusters}',
        '',
        '| terrain | true c1 [W] (Table 1) | predicted c1 [W] (mean, seen cells) | sd [W] '
        '| cells | mean, interior cells [W] | interior cells |',
        '|---|---:|---:|---:|---:|---:|---:|',
    ]
    for t in sorted(TERRAINS, key=lambda t: -TABLE1[t].c1):
        pred, n = r.per_terrain.get(t, (float('nan'), 0))
        if n == 0 and r.scenario != 'yard':
            continue  # not in this world
        sd = r.per_terrain_sd.get(t, float('nan'))
        inner, n_inner = r.per_terrain_interior.get(t, (float('nan'), 0))
        lines.append(
            f'| {TABLE1[t].name} | {TABLE1[t].c1:.1f} | {pred:.2f} | {sd:.2f} | {n} '
            f'| {inner:.2f} | {n_inner} |'
        )
    lines += [
        '',
        '| path | cost under the true c1, eq. (4) [W m] |',
        '|---|---:|',
        f'| planned on the predicted costmap | {r.path_cost_true:.2f} |',
        f'| true optimum | {r.optimum_cost_true:.2f} |',
        f'| Delta | {percent(r.delta_percent)} % |',
        f'| planned with a batch model of the same trail | {r.batch_path_cost_true:.2f} |',
        f'| online vs batch | {r.online_vs_batch_percent:+.2f} % |',
        '',
        f'Hard-terrain cells (black-fabric floor, slope) on the planned path: '
        f'{r.hard_cells_on_path}; on the straight line start-goal: '
        f'{r.hard_cells_on_straight}.',
        '',
    ]
    if r.types_by_refit:
        last_point, last = r.types_by_refit[-1]
        lines += [
            f'Terrain types of /terrain_som/terrain_types (model of refit point {last_point}; '
            f'dominant type of each terrain over {len(r.types_by_refit)} refits):',
            '',
            '| terrain | dominant type | share of its seen cells | type at each refit |',
            '|---|---:|---:|---|',
        ]
        for t in sorted(TERRAINS, key=lambda t: -TABLE1[t].c1):
            if t in last:
                history = ' '.join(str(s[t][0]) if t in s else '-' for _, s in r.types_by_refit)
                n, share, _ = last[t]
                lines.append(f'| {TABLE1[t].name} | {n} | {100 * share:.0f} % | {history} |')
        lines.append('')
    return '\n'.join(lines)


def profiles_markdown(results: dict[str, DemoResult]) -> str:
    """Both descriptor profiles side by side: per-terrain predicted c1, errors, ranks, path."""
    from scipy.stats import spearmanr

    names = list(results)
    order = [
        t
        for t in sorted(TERRAINS, key=lambda t: -TABLE1[t].c1)
        if any(r.per_terrain.get(t, (0, 0))[1] for r in results.values())
    ]
    lines = [
        '## Descriptor profiles side by side (the same bag)',
        '',
        '| terrain | true c1 [W] (Table 1) | '
        + ' | '.join(f'{n}: predicted c1, mean (sd) [W]' for n in names)
        + ' |',
        '|---|---:|' + '---:|' * len(names),
    ]
    for t in order:
        cells = [
            f'{results[n].per_terrain.get(t, (math.nan, 0))[0]:.2f} '
            f'({results[n].per_terrain_sd.get(t, math.nan):.2f})'
            for n in names
        ]
        lines.append(f'| {TABLE1[t].name} | {TABLE1[t].c1:.1f} | ' + ' | '.join(cells) + ' |')

    def row(label: str, values: list[str]) -> None:
        lines.append(f'| {label} | | ' + ' | '.join(values) + ' |')

    errors, errors_inner, ranks = [], [], []
    true = np.array([TABLE1[t].c1 for t in order])
    for n in names:
        pred = np.array([results[n].per_terrain.get(t, (np.nan, 0))[0] for t in order])
        ok = np.isfinite(pred)
        errors.append(f'{np.max(np.abs(pred[ok] - true[ok])):.2f}' if ok.any() else 'nan')
        inner = np.array([results[n].per_terrain_interior.get(t, (np.nan, 0))[0] for t in order])
        ok_in = np.isfinite(inner)
        errors_inner.append(
            f'{np.max(np.abs(inner[ok_in] - true[ok_in])):.2f}' if ok_in.any() else 'nan'
        )
        rho = spearmanr(pred[ok], true[ok]).statistic if ok.sum() > 2 else float('nan')
        ranks.append(f'{rho:.2f}')
    row('largest abs. error vs Table 1 [W]', errors)
    row('the same over interior cells [W]', errors_inner)
    row('rank correlation (Spearman, seen terrains)', ranks)
    deltas = [results[n].delta_percent for n in names]
    row(
        'path Delta vs the true optimum [%]',
        [percent(d) for d in deltas],
    )
    row('hard cells on the planned path', [str(results[n].hard_cells_on_path) for n in names])
    row(
        'online vs batch model (same trail), path cost [%]',
        [f'{results[n].online_vs_batch_percent:+.2f}' for n in names],
    )
    row('terrain types (k-means + DB)', [str(results[n].clusters) for n in names])
    lines.append('')
    return '\n'.join(lines)


def run_profiles(
    out: Path,
    bag: Path,
    profiles: tuple[str, ...],
    seed: int = 0,
    progress: bool = True,
    params: dict[str, dict[str, Any]] | None = None,
    writing: StreamedYard | None = None,
) -> str:
    """Run the demo once per profile (the first in ``out``, others in ``out/<profile>``).

    Returns the summary (the first profile's, then the side-by-side table when there are
    several), without the total wall time line.  ``writing``: the yard streamed from the
    simulator, for the first profile (see :func:`yard_source`); the others replay the bag.
    """
    results = {}
    for i, profile in enumerate(profiles):
        where = out if i == 0 else out / profile
        where.mkdir(parents=True, exist_ok=True)
        results[profile] = run_demo(
            where,
            bag,
            seed=seed,
            progress=progress,
            descriptor=profile,
            params=params,
            writing=writing,
        )
        if writing is not None:
            writing.finish()
            writing = None
        if i > 0:
            (where / 'summary.md').write_text(summary_markdown(results[profile]))
    text = summary_markdown(results[profiles[0]])
    if len(profiles) > 1:
        text += '\n' + profiles_markdown(results)
        other = profiles[1]
        text += f"\nThe `{other}` run's own summary and pictures: {out / other}.\n\n"
    return text
