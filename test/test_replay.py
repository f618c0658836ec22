"""Tests of ``terrain_som replay``: DDS and in-process replay of simulated yard bags.

One 120 s yard bag (12 gait cycles) is generated per session, in MCAP and in sqlite3,
plus a copy whose topics have other names (/robot/...) and an MCAP file cut in the middle.
The reference is the in-process (``--into-graph``) replay: deterministic, so the DDS
replays must give exactly its gait costs, and a second in-process replay exactly its
model.  The learner refits every 30 descriptors here (min_samples = retrain_every = 30)
so that several background refits run during one replay.  Timings are printed (pytest -s).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from terrain_som.ros import topics
from terrain_som.ros.bag import BagError, BagWriter, iter_bag

REPO = Path(__file__).resolve().parents[1]
BAG_SECONDS = 120.0
LEARNER = {'min_samples': 30, 'retrain_every': 30}
REMAP = {topics.CAMERA_POINTS: '/robot/points', topics.IMU: '/robot/imu',
         topics.ODOM: '/robot/odom', topics.BATTERY: '/robot/battery'}


@pytest.fixture(scope='session')
def bags(tmp_path_factory) -> dict[str, Path]:
    """The yard bag in MCAP and sqlite3, renamed topics, and a truncated MCAP copy."""
    from terrain_som.sim.cli import write_yard_bag
    root = tmp_path_factory.mktemp('replay_bags')
    out = {}
    t0 = time.perf_counter()
    for storage in ('mcap', 'sqlite3'):
        out[storage] = root / f'yard_{storage}'
        write_yard_bag(out[storage], seed=0, storage=storage, duration_s=BAG_SECONDS)
    out['renamed'] = root / 'yard_renamed'
    with BagWriter(out['renamed']) as w:
        for name, new in REMAP.items():
            w.add_topic(new, topics.TYPES[name], qos='sensor')
        for m in iter_bag(out['mcap']):
            w.write(REMAP[m.topic], m.rawdata, m.stamp_ns)
    out['truncated'] = root / 'yard_truncated'
    shutil.copytree(out['mcap'], out['truncated'])
    (mcap,) = out['truncated'].glob('*.mcap')
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    print(f'\n[replay] bags generated in {time.perf_counter() - t0:.1f} s')
    return out


def make_nodes(context, state_dir: Path, bus=None) -> dict:
    """The five nodes (learner state in ``state_dir``), on ``bus`` if given."""
    from terrain_som.ros.compose import node_classes
    from rosgraph import overrides
    params = {'learner_node': {'state_dir': str(state_dir), **LEARNER}}
    return {name: cls(bus=bus, context=context,
                      parameter_overrides=overrides(params.get(name, {})))
            for name, cls in node_classes().items()}


def cost_rows(msgs) -> np.ndarray:
    """Vector3Stamped gait costs -> (n, 4) array of (stamp [s], c1 [W], c2 [m/s], c3)."""
    return np.array([(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                      m.vector.x, m.vector.y, m.vector.z) for m in msgs]).reshape(-1, 4)


def into_graph(bag: Path, state_dir: Path, remap: dict | None = None) -> dict:
    """Replay ``bag`` into fresh in-process nodes; gait costs, final prototypes, stats."""
    import rclpy

    from terrain_som.ros.compose import destroy_nodes
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.replay import replay_into_graph
    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    nodes = {}
    try:
        nodes = make_nodes(context, state_dir, bus)
        costs = []
        bus.subscribe(topics.GAIT_COSTS, costs.append)
        stats = replay_into_graph(str(bag), bus, remap=remap)
        learner = nodes['learner_node'].learner
        assert learner.wait_for_refit(timeout=60)
        fitted = getattr(learner.model, 'is_fitted', False)
        return {'costs': cost_rows(costs),
                'protos': learner.model.prototypes.copy() if fitted else None,
                'samples': learner.n_samples, 'refits': learner.counters['refits_done'],
                'stats': stats}
    finally:
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)


@pytest.fixture(scope='session')
def reference(bags, tmp_path_factory) -> dict:
    """In-process replay of the MCAP bag: the result every other replay is compared to."""
    r = into_graph(bags['mcap'], tmp_path_factory.mktemp('state_ref'))
    print(f'[replay] --into-graph: {r["stats"].bag_time:.0f} s of bag time in '
          f'{r["stats"].wall_time:.2f} s ({sum(r["stats"].messages.values())} messages)')
    return r


def cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """``python -m terrain_som ARGS`` in this test's ROS domain (env inherited)."""
    return subprocess.run([sys.executable, '-m', 'terrain_som', *args], cwd=REPO,
                          env=dict(os.environ), capture_output=True, text=True,
                          timeout=timeout)


def saved_prototypes(state_dir: Path) -> np.ndarray:
    with np.load(state_dir / 'model.npz', allow_pickle=False) as z:
        return z['prototypes'].reshape(-1, z['prototypes'].shape[-1])


# ----------------------------------------------------------------- small pieces

def test_parse_remaps() -> None:
    from terrain_som.ros.replay import parse_remaps
    assert parse_remaps(['/a:=/b', '/c:=/d/e']) == {'/a': '/b', '/c': '/d/e'}
    assert parse_remaps([]) == {}
    for bad in ('/a', ':=/b', '/a:=', '/a=/b'):
        with pytest.raises(ValueError, match='FROM:=TO'):
            parse_remaps([bad])


def test_message_class_and_bad_types() -> None:
    from sensor_msgs.msg import Imu

    from terrain_som.ros.bag import message_class
    assert message_class('sensor_msgs/msg/Imu') is Imu
    assert message_class('sensor_msgs/Imu') is Imu
    with pytest.raises(ValueError, match="must look like 'pkg/msg/Name'"):
        message_class('Imu')


def test_scan_topics_tolerates_damage(bags) -> None:
    from terrain_som.ros.replay import scan_topics
    full, span = scan_topics(str(bags['mcap']))
    assert {k: v[0] for k, v in full.items()} == {
        t: topics.TYPES[t] for t in (topics.CAMERA_POINTS, topics.IMU, topics.ODOM,
                                     topics.BATTERY)}
    assert span == pytest.approx(BAG_SECONDS, abs=0.1)
    assert all('best_effort' in qos for _, qos in full.values())
    cut, cut_span = scan_topics(str(bags['truncated']))
    assert set(cut) <= set(full) and 0 < cut_span < span


# ------------------------------------------------------------- in-process replay

def test_into_graph_learns_and_is_deterministic(bags, reference, tmp_path) -> None:
    r = reference
    n_cycles = len(r['costs'])
    assert n_cycles >= 0.8 * BAG_SECONDS / 10.0   # one gait cycle per 10 s of walking
    assert np.isfinite(r['costs']).all()
    assert np.all(np.diff(r['costs'][:, 0]) > 0)
    assert (r['costs'][:, 1] > 0).all()           # c1: power [W]
    assert r['samples'] > 3 * LEARNER['retrain_every']
    assert r['refits'] >= 3
    counts = r['stats'].messages
    assert counts[topics.IMU] == pytest.approx(100 * BAG_SECONDS, rel=0.01)
    again = into_graph(bags['mcap'], tmp_path / 'state')
    assert np.array_equal(again['protos'], r['protos'])      # bit-identical model
    assert np.array_equal(again['costs'], r['costs'])
    assert again['samples'] == r['samples']
    assert np.isfinite(r['protos']).all() and np.ptp(r['protos'][:, 5]) > 0


def test_sqlite3_gives_the_same_as_mcap(bags, reference, tmp_path) -> None:
    r = into_graph(bags['sqlite3'], tmp_path / 'state')
    assert r['stats'].messages == reference['stats'].messages
    assert np.array_equal(r['costs'], reference['costs'])
    assert np.array_equal(r['protos'], reference['protos'])


def test_remap_into_graph(bags, reference, tmp_path) -> None:
    back = {new: old for old, new in REMAP.items()}
    r = into_graph(bags['renamed'], tmp_path / 'state', remap=back)
    assert np.array_equal(r['costs'], reference['costs'])
    assert np.array_equal(r['protos'], reference['protos'])
    none = into_graph(bags['renamed'], tmp_path / 'state_unmapped')
    assert len(none['costs']) == 0 and none['protos'] is None
    assert sum(none['stats'].messages.values()) == 0


def test_cli_into_graph_with_remap_and_params(bags, reference, tmp_path) -> None:
    """The command line: --remap, --record, --ros-args parameters, the saved model."""
    state, record = tmp_path / 'state', tmp_path / 'outputs'
    remaps = [f'{new}:={old}' for old, new in REMAP.items()]
    t0 = time.perf_counter()
    res = cli('replay', str(bags['renamed']), '--into-graph', '--record', str(record),
              '--remap', *remaps, '--ros-args', '-p', f'learner_node:state_dir:={state}',
              *[a for k, v in LEARNER.items() for a in ('-p', f'learner_node:{k}:={v}')])
    print(f'[replay] CLI --into-graph (process included): {time.perf_counter() - t0:.1f} s')
    assert res.returncode == 0, res.stderr[-3000:]
    m = re.search(r'replayed (\d+) messages over ([\d.]+) s', res.stdout)
    assert m and int(m[1]) == sum(reference['stats'].messages.values())
    assert float(m[2]) == pytest.approx(BAG_SECONDS, abs=0.1)
    assert np.array_equal(saved_prototypes(state), reference['protos'])
    recorded = [x for x in iter_bag(record) if x.topic == topics.GAIT_COSTS]
    from terrain_som.ros.bag import deserialize
    rows = cost_rows([deserialize(x.msgtype, x.rawdata) for x in recorded])
    assert np.array_equal(rows, reference['costs'])


def test_into_graph_truncated_bag_delivers_then_fails(bags, reference, tmp_path) -> None:
    delivered = []
    import rclpy

    from terrain_som.ros.compose import destroy_nodes
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.replay import replay_into_graph
    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    nodes = make_nodes(context, tmp_path / 'state', bus)
    try:
        with pytest.raises(BagError) as err:
            replay_into_graph(str(bags['truncated']), bus,
                              on_message=lambda topic, msg, t: delivered.append(topic))
    finally:
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)
    (mcap,) = bags['truncated'].glob('*.mcap')
    text = str(err.value)
    assert str(mcap) in text and 'byte offset' in text
    n = int(re.search(r'after (\d+) messages', text)[1])
    assert 0 < len(delivered) == n < sum(reference['stats'].messages.values())


# -------------------------------------------------------------------- DDS replay

def dds_replay(bag: Path, state_dir: Path, expected: int | None, *speed: str,
               returncode: int = 0) -> tuple[np.ndarray, float, subprocess.CompletedProcess]:
    """Composed nodes here, ``terrain_som replay`` in a subprocess; gait costs received.

    Waits (up to 15 s after the replay ended) for ``expected`` gait costs, then 0.3 s more
    so that extra ones would be seen too; ``expected=None``: until no new cost came for
    3 s.  The replay must exit with ``returncode``.
    """
    from geometry_msgs.msg import Vector3Stamped

    from rosgraph import RosGraph
    from terrain_som.ros.compose import node_classes
    params = {'learner_node': {'state_dir': str(state_dir), **LEARNER}}
    with RosGraph({cls: params.get(name, {}) for name, cls in node_classes().items()}) as g:
        got = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(1000))
        g.wait_matched_publishers(topics.GAIT_COSTS)
        t0 = time.perf_counter()
        res = cli('replay', str(bag), *speed)
        wall = time.perf_counter() - t0
        assert res.returncode == returncode, res.stderr[-3000:]
        end = time.monotonic() + 15.0
        if expected is None:
            last = -1
            while time.monotonic() < end and (len(got) != last or not got):
                last = len(got)
                time.sleep(3.0)
        else:
            while len(got) < expected and time.monotonic() < end:
                time.sleep(0.05)
            time.sleep(0.3)
        return cost_rows(list(got)), wall, res


DDS_SECONDS = 40.0   # DDS replays are paced by the nodes' throughput: a shorter bag


@pytest.fixture(scope='session')
def dds_bags(tmp_path_factory) -> dict:
    """A 40 s yard bag, its renamed copy, and the in-process reference replay of it."""
    from terrain_som.sim.cli import write_yard_bag
    root = tmp_path_factory.mktemp('dds_bags')
    out = {'mcap': root / 'yard', 'renamed': root / 'yard_renamed'}
    write_yard_bag(out['mcap'], seed=1, duration_s=DDS_SECONDS)
    with BagWriter(out['renamed']) as w:
        for name, new in REMAP.items():
            w.add_topic(new, topics.TYPES[name], qos='sensor')
        for m in iter_bag(out['mcap']):
            w.write(REMAP[m.topic], m.rawdata, m.stamp_ns)
    out['reference'] = into_graph(out['mcap'], root / 'state_ref')
    assert len(out['reference']['costs']) >= 3
    return out


@pytest.mark.ros
def test_dds_rate_with_remap_gives_the_reference_gait_costs(dds_bags, tmp_path) -> None:
    """--rate 3 (1x would take 40 s) of the renamed bag, remapped back: the same gait costs.

    3x is about what the five nodes under rclpy's multi-threaded executor keep up with on
    this 2-core machine (about 160 messages per second of bag time, /odom to 4 readers).
    """
    ref = dds_bags['reference']['costs']
    remaps = [f'{new}:={old}' for old, new in REMAP.items()]
    costs, wall, res = dds_replay(dds_bags['renamed'], tmp_path / 'state', len(ref),
                                  '--rate', '3', '--remap', *remaps)
    print(f'[replay] DDS --rate 3: {DDS_SECONDS:.0f} s of bag time in {wall:.1f} s '
          f'(process included); {res.stdout.strip()}')
    assert wall >= DDS_SECONDS / 3
    assert np.array_equal(costs, ref)


@pytest.mark.ros
# Lossless because the nodes subscribe the streams KEEP_ALL (topics.stream_qos): an
# acknowledged sample stays queued until the node takes it.
def test_dds_max_speed_gives_the_reference_gait_costs(dds_bags, tmp_path) -> None:
    ref = dds_bags['reference']['costs']
    costs, wall, res = dds_replay(dds_bags['mcap'], tmp_path / 'state', len(ref),
                                  '--max-speed')
    print(f'[replay] DDS --max-speed: {DDS_SECONDS:.0f} s of bag time in {wall:.1f} s '
          f'(process included); {res.stdout.strip()}')
    assert np.array_equal(costs, ref)


@pytest.mark.ros
def test_dds_truncated_bag_fails_naming_the_file_and_offset(bags) -> None:
    """`terrain_som replay` over DDS on a cut bag plays up to the damage, then exits 1."""
    res = cli('replay', str(bags['truncated']), '--max-speed')
    (mcap,) = bags['truncated'].glob('*.mcap')
    assert res.returncode == 1
    assert str(mcap) in res.stderr and 'byte offset' in res.stderr, res.stderr[-2000:]
    assert int(re.search(r'after (\d+) messages', res.stderr)[1]) > 1000


@pytest.mark.ros
def test_dds_truncated_bag_feeds_the_nodes_up_to_the_damage(dds_bags, tmp_path) -> None:
    """With the five nodes attached, a cut bag still delivers everything before the damage.

    The cut bag is a prefix of the reference bag, so the gait costs the nodes compute
    from it over DDS are the reference's first ones, and the replay exits 1.
    """
    cut = tmp_path / 'cut'
    shutil.copytree(dds_bags['mcap'], cut)
    (mcap,) = cut.glob('*.mcap')
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) * 3 // 4])
    ref = dds_bags['reference']['costs']
    costs, _, res = dds_replay(cut, tmp_path / 'state', None, '--max-speed', returncode=1)
    assert str(mcap) in res.stderr and 'byte offset' in res.stderr, res.stderr[-2000:]
    print(f'[replay] DDS cut bag: {len(costs)} of {len(ref)} gait costs; '
          f'{res.stderr.strip().splitlines()[-1]}')
    assert 1 <= len(costs) < len(ref)
    assert np.array_equal(costs, ref[:len(costs)])
