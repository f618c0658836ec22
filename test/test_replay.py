"""Tests of ``terrain_som replay``: DDS and in-process replay of simulated yard bags.

One 120 s yard bag (12 gait cycles) is generated per session, in MCAP and in sqlite3,
plus a copy whose topics have other names (/robot/...) and an MCAP file cut in the middle.
The reference is the in-process (``--into-graph``) replay: deterministic, so the DDS
replays must give exactly its gait costs, and a second in-process replay exactly its
model.  The learner refits every 30 descriptors here (min_samples = retrain_every = 30)
so that several background refits run during one replay.  A 60 s bag at other stream
rates (IMU 50 Hz, odometry 25 Hz, battery 10 Hz, a 640 x 480 cloud every 5 s) is replayed
over DDS at full speed, 5x and 1x: the streams reach the nodes out of step, the gait
costs must still be the in-process ones.  Timings are printed (pytest -s).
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
REMAP = {
    topics.absolute(topics.CAMERA_POINTS): '/robot/points',
    topics.absolute(topics.IMU): '/robot/imu',
    topics.absolute(topics.ODOM): '/robot/odom',
    topics.absolute(topics.BATTERY): '/robot/battery',
}


@pytest.fixture(scope='session')
def bags(tmp_path_factory) -> dict[str, Path]:
    """The yard bag in MCAP and sqlite3, renamed topics, and a truncated MCAP copy."""
    from terrain_som.ros.simulate import write_yard_bag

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
    mcap.write_bytes(data[: len(data) // 2])
    print(f'\n[replay] bags generated in {time.perf_counter() - t0:.1f} s')
    return out


def make_nodes(context, state_dir: Path, bus=None) -> dict:
    """The five nodes (learner state in ``state_dir``), on ``bus`` if given."""
    from rosgraph import overrides

    from terrain_som.ros.compose import node_classes

    params = {'learner_node': {'state_dir': str(state_dir), **LEARNER}}
    return {
        name: cls(bus=bus, context=context, parameter_overrides=overrides(params.get(name, {})))
        for name, cls in node_classes().items()
    }


def cost_rows(msgs) -> np.ndarray:
    """Vector3Stamped gait costs -> (n, 4) array of (stamp [s], c1 [W], c2 [m/s], c3)."""
    return np.array(
        [
            (
                m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                m.vector.x,
                m.vector.y,
                m.vector.z,
            )
            for m in msgs
        ]
    ).reshape(-1, 4)


def into_graph(bag: Path, state_dir: Path, remap: dict | None = None) -> dict:
    """Replay ``bag`` into fresh in-process nodes; gait costs, final prototypes, stats."""
    import rclpy

    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes
    from terrain_som.ros.replay.in_process import replay_into_graph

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
        return {
            'costs': cost_rows(costs),
            'protos': learner.model.prototypes.copy() if fitted else None,
            'samples': learner.n_samples,
            'trail': learner.trail()[1],
            'refits': learner.counters['refits_done'],
            'stats': stats,
        }
    finally:
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)


@pytest.fixture(scope='session')
def reference(bags, tmp_path_factory) -> dict:
    """In-process replay of the MCAP bag: the result every other replay is compared to."""
    r = into_graph(bags['mcap'], tmp_path_factory.mktemp('state_ref'))
    print(
        f'[replay] --into-graph: {r["stats"].bag_time:.0f} s of bag time in '
        f'{r["stats"].wall_time:.2f} s ({sum(r["stats"].messages.values())} messages)'
    )
    return r


def cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """``python -m terrain_som ARGS`` in this test's ROS domain (env inherited)."""
    return subprocess.run(
        [sys.executable, '-m', 'terrain_som', *args],
        cwd=REPO,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def saved_prototypes(state_dir: Path) -> np.ndarray:
    with np.load(state_dir / 'model.npz', allow_pickle=False) as z:
        return z['prototypes'].reshape(-1, z['prototypes'].shape[-1])


# ----------------------------------------------------------------- small pieces


def test_parse_remaps() -> None:
    from terrain_som.ros.replay.selection import parse_remaps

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
    from terrain_som.ros.replay.in_process import scan_topics

    full, span = scan_topics(str(bags['mcap']))
    assert {k: v[0] for k, v in full.items()} == {
        topics.absolute(t): topics.TYPES[t]
        for t in (topics.CAMERA_POINTS, topics.IMU, topics.ODOM, topics.BATTERY)
    }
    assert span == pytest.approx(BAG_SECONDS, abs=0.1)
    assert all('best_effort' in qos for _, qos in full.values())
    cut, cut_span = scan_topics(str(bags['truncated']))
    assert set(cut) <= set(full) and 0 < cut_span < span


# ------------------------------------------------------------- in-process replay


def test_into_graph_learns_and_is_deterministic(bags, reference, tmp_path) -> None:
    r = reference
    n_cycles = len(r['costs'])
    assert n_cycles >= 0.8 * BAG_SECONDS / 10.0  # one gait cycle per 10 s of walking
    assert np.isfinite(r['costs']).all()
    assert np.all(np.diff(r['costs'][:, 0]) > 0)
    assert (r['costs'][:, 1] > 0).all()  # c1: power [W]
    assert r['samples'] > 3 * LEARNER['retrain_every']
    assert r['refits'] >= 3
    counts = r['stats'].messages
    assert counts[topics.absolute(topics.IMU)] == pytest.approx(100 * BAG_SECONDS, rel=0.01)
    again = into_graph(bags['mcap'], tmp_path / 'state')
    assert np.array_equal(again['protos'], r['protos'])  # bit-identical model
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
    res = cli(
        'replay',
        str(bags['renamed']),
        '--into-graph',
        '--record',
        str(record),
        '--remap',
        *remaps,
        '--ros-args',
        '-p',
        f'learner_node:state_dir:={state}',
        *[a for k, v in LEARNER.items() for a in ('-p', f'learner_node:{k}:={v}')],
    )
    print(f'[replay] CLI --into-graph (process included): {time.perf_counter() - t0:.1f} s')
    assert res.returncode == 0, res.stderr[-3000:]
    m = re.search(r'replayed (\d+) messages over ([\d.]+) s', res.stdout)
    assert m and int(m[1]) == sum(reference['stats'].messages.values())
    assert float(m[2]) == pytest.approx(BAG_SECONDS, abs=0.1)
    assert np.array_equal(saved_prototypes(state), reference['protos'])
    recorded = [x for x in iter_bag(record) if x.topic == topics.absolute(topics.GAIT_COSTS)]
    from terrain_som.ros.bag import deserialize

    rows = cost_rows([deserialize(x.msgtype, x.rawdata) for x in recorded])
    assert np.array_equal(rows, reference['costs'])


def test_into_graph_truncated_bag_delivers_then_fails(bags, reference, tmp_path) -> None:
    delivered = []
    import rclpy

    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes
    from terrain_som.ros.replay.in_process import replay_into_graph

    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    nodes = make_nodes(context, tmp_path / 'state', bus)
    try:
        with pytest.raises(BagError) as err:
            replay_into_graph(
                str(bags['truncated']),
                bus,
                on_message=lambda topic, msg, t: delivered.append(topic),
            )
    finally:
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)
    (mcap,) = bags['truncated'].glob('*.mcap')
    text = str(err.value)
    assert str(mcap) in text and 'byte offset' in text
    n = int(re.search(r'after (\d+) messages', text)[1])
    assert 0 < len(delivered) == n < sum(reference['stats'].messages.values())


# -------------------------------------------------------------------- DDS replay


def dds_replay(
    bag: Path,
    state_dir: Path,
    expected: int | None,
    *speed: str,
    returncode: int = 0,
    inspect=None,
    node_params: dict | None = None,
) -> tuple[np.ndarray, float, subprocess.CompletedProcess]:
    """Composed nodes here, ``terrain_som replay`` in a subprocess; gait costs received.

    After the replay, waits until the proprioception node has taken every battery, odom
    and IMU message of the bag (of a damaged bag: those before the damage) from its
    queues, or has taken none for 5 s (up to 120 s:
    on this shared machine the nodes can lag the replay by tens of seconds), then up to
    10 s for ``expected`` gait costs and 0.3 s more so that extra ones would be seen too;
    ``expected=None``: until no new cost came for 3 s.  The replay must exit with ``returncode``.
    ``inspect(graph)`` is called last, before the nodes stop; ``node_params`` adds
    parameters by node name.
    """
    from geometry_msgs.msg import Vector3Stamped
    from rosgraph import RosGraph

    from terrain_som.ros.bag import bag_info
    from terrain_som.ros.compose import node_classes
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    params = {'learner_node': {'state_dir': str(state_dir), **LEARNER}}
    for name, extra in (node_params or {}).items():
        params[name] = {**params.get(name, {}), **extra}
    by_type = {'sensor_msgs/msg/BatteryState': 'battery', 'nav_msgs/msg/Odometry': 'odom'}
    by_type['sensor_msgs/msg/Imu'] = 'imu'
    inputs = {}
    # a damaged bag: the messages before the damage, which the replay plays
    for t in bag_info(bag, tolerant=returncode != 0)['topics'].values():
        if t['type'] in by_type:
            inputs[by_type[t['type']]] = t['count']
    with RosGraph({cls: params.get(name, {}) for name, cls in node_classes().items()}) as g:
        got = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(1000))
        g.wait_matched_publishers(topics.GAIT_COSTS)
        t0 = time.perf_counter()
        res = cli('replay', str(bag), *speed)
        wall = time.perf_counter() - t0
        assert res.returncode == returncode, res.stderr[-3000:]
        proprio = g.node(ProprioceptionNode)

        def taken() -> tuple[int, ...]:
            return tuple(proprio.counters[f'{k}.received'] for k in inputs)

        # until every input message is taken, or none was for 5 s (the replay's writers
        # give the readers 5 s to acknowledge the tail before it exits)
        deadline, last, since = time.monotonic() + 120.0, None, time.monotonic()

        def missing() -> bool:
            return any(n < want for n, want in zip(taken(), inputs.values()))

        while missing() and time.monotonic() < deadline:
            if taken() != last:
                last, since = taken(), time.monotonic()
            elif time.monotonic() - since > 5.0:
                break
            time.sleep(0.05)
        # a liveness bound, not a speed test: at --max-speed the nodes work through what
        # DDS queued for them (KEEP_ALL) long after the replay has returned
        end = time.monotonic() + (15.0 if expected is None else 180.0)
        if expected is None:
            last = -1
            while time.monotonic() < end and (len(got) != last or not got):
                last = len(got)
                time.sleep(3.0)
        else:
            while len(got) < expected and time.monotonic() < end:
                time.sleep(0.05)
            time.sleep(0.3)
        if inspect is not None:
            inspect(g)
        return cost_rows(list(got)), wall, res


DDS_SECONDS = 40.0  # DDS replays are paced by the nodes' throughput: a shorter bag


@pytest.fixture(scope='session')
def dds_bags(tmp_path_factory) -> dict:
    """A 40 s yard bag, its renamed copy, and the in-process reference replay of it."""
    from terrain_som.ros.simulate import write_yard_bag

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
    costs, wall, res = dds_replay(
        dds_bags['renamed'], tmp_path / 'state', len(ref), '--rate', '3', '--remap', *remaps
    )
    print(
        f'[replay] DDS --rate 3: {DDS_SECONDS:.0f} s of bag time in {wall:.1f} s '
        f'(process included); {res.stdout.strip()}'
    )
    assert wall >= DDS_SECONDS / 3
    assert np.array_equal(costs, ref)


@pytest.mark.ros
# Lossless because the nodes subscribe the streams KEEP_ALL (topics.stream_qos): an
# acknowledged sample stays queued until the node takes it.
def test_dds_max_speed_gives_the_reference_gait_costs(dds_bags, tmp_path) -> None:
    ref = dds_bags['reference']['costs']
    costs, wall, res = dds_replay(dds_bags['mcap'], tmp_path / 'state', len(ref), '--max-speed')
    print(
        f'[replay] DDS --max-speed: {DDS_SECONDS:.0f} s of bag time in {wall:.1f} s '
        f'(process included); {res.stdout.strip()}'
    )
    assert np.array_equal(costs, ref)


OUT_OF_STEP_SECONDS = 60.0


@pytest.fixture(scope='session')
def out_of_step_bag(tmp_path_factory) -> dict:
    """A 60 s yard bag at rates other than the simulator's, and its in-process reference.

    IMU 50 Hz, odometry 25 Hz, battery 10 Hz and a 640 x 480 cloud (4.4 MB) every 5 s:
    replayed at full speed, the executor takes one message per subscription and turn,
    so the battery runs up to 0.8 x 60 s ahead of the IMU in stamp time.
    """
    from terrain_som.ros.simulate import write_yard_bag
    from terrain_som.sim.camera import CameraModel
    from terrain_som.sim.robot import RobotModel

    root = tmp_path_factory.mktemp('out_of_step')
    bag = root / 'yard_out_of_step'
    write_yard_bag(
        bag,
        seed=2,
        duration_s=OUT_OF_STEP_SECONDS,
        camera=CameraModel(width=640, height=480, rate=0.2),
        robot=RobotModel(imu_rate=50.0, odom_rate=25.0, battery_rate=10.0),
    )
    ref = into_graph(bag, root / 'state_ref')
    assert ref['stats'].messages == {
        topics.absolute(topics.CAMERA_POINTS): 12,
        topics.absolute(topics.IMU): 3000,
        topics.absolute(topics.ODOM): 1500,
        topics.absolute(topics.BATTERY): 600,
    }
    assert len(ref['costs']) == 5  # [50, 60) never completes: no sample stamped >= 60 s
    return {'bag': bag, 'reference': ref}


@pytest.mark.ros
@pytest.mark.timeout(400)
@pytest.mark.parametrize(
    'speed', [('--max-speed',), ('--rate', '5'), ('--rate', '1')], ids=['max', '5x', '1x']
)
def test_out_of_step_bag_gives_the_reference_at_every_speed(
    out_of_step_bag, tmp_path, speed
) -> None:
    """The gait costs of a --max-speed, 5x and 1x DDS replay equal the in-process ones,
    and the learner pairs every one of them with the poses of its window."""
    from rosgraph import RosGraph

    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.nodes.learner_node import LearnerNode
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    kinds = ('imu', 'odom', 'battery')
    ref = out_of_step_bag['reference']['costs']
    seen = {}

    def learner_paired_all(g) -> None:
        learner = g.node(LearnerNode)
        RosGraph.wait_for(
            lambda: learner.counters['gait_costs.paired'] >= len(ref), 30.0, 'the pairing'
        )
        seen.update(learner.counters)
        seen['integrated'] = g.node(FeatureNode).counters['cloud.integrated']
        seen['trail'] = learner.learner.trail()[1]
        seen['taken'] = {k: g.node(ProprioceptionNode).counters[f'{k}.received'] for k in kinds}

    costs, wall, res = dds_replay(
        out_of_step_bag['bag'],
        tmp_path / 'state',
        len(ref),
        *speed,
        inspect=learner_paired_all,
        # reliable: Fast DDS loses most 4.4 MB frames sent best effort (README, Reliability)
        node_params={'feature_node': {'cloud_reliability': 'reliable'}},
    )
    print(
        f'[replay] out-of-step bag, DDS {" ".join(speed)}: {OUT_OF_STEP_SECONDS:.0f} s of bag '
        f'time in {wall:.1f} s (process included); {res.stdout.strip()}; '
        f'proprioception took {seen["taken"]}; '
        f'{seen["integrated"]} of 12 clouds integrated; learner: '
        f'{seen["descriptors.stored"]} descriptors from {seen["gait_costs.paired"]} cycles, '
        f'trail equal to the in-process one: '
        f'{np.array_equal(seen["trail"], out_of_step_bag["reference"]["trail"])}'
    )
    assert np.array_equal(costs, ref)
    assert seen['gait_costs.accepted'] == len(ref)
    assert seen['gait_costs.paired'] == len(ref)
    assert seen.get('gait_costs.short_of_poses', 0) == 0


#: A reader process like the nodes' IMU subscription (reliable, KEEP_ALL): prints READY,
#: FIRST at its first message, and at the end (8 s without one) the stamps it missed.
STALLED_READER = """
import sys, time
import rclpy
from sensor_msgs.msg import Imu
from terrain_som.ros import topics
rclpy.init()
node = rclpy.create_node('stalled_reader')
got = set()
node.create_subscription(Imu, '/imu/data', lambda m: got.add(m.header.stamp.sec * 10**9
    + m.header.stamp.nanosec), topics.stream_qos('reliable'))
print('READY', flush=True)
last, since = 0, time.monotonic()
while not got or time.monotonic() - since < 8.0:
    rclpy.spin_once(node, timeout_sec=0.05)
    if len(got) != last:
        if not last:
            print('FIRST', flush=True)
        last, since = len(got), time.monotonic()
want = [int(sys.argv[1]) + k * int(sys.argv[2]) for k in range(int(sys.argv[3]))]
print('MISSED', [k for k, ns in enumerate(want) if ns not in got], flush=True)
"""


@pytest.mark.ros
def test_dds_replay_repairs_what_a_stalled_reader_missed(tmp_path) -> None:
    """A reader process stalled for 4 s (SIGSTOP: what a loaded machine does to a node)
    while a 200 Hz IMU stream plays at 1x still gets every sample, and the replay exits 0.

    800 samples arrive during the stall, more than Fast DDS's shared-memory port queue
    holds (512): the rest must be repaired after the stall.  With the replay's former
    KEEP_LAST 100 writers they were overwritten first and lost (docs/replay_lossless.md).
    """
    import signal

    from sensor_msgs.msg import Imu

    t0, period, n = 1_000 * 10**9, 5 * 10**6, 2000
    bag = tmp_path / 'imu_200hz'
    with BagWriter(bag) as w:
        w.add_topic('/imu/data', topics.TYPES[topics.IMU], qos='sensor')
        for k in range(n):
            msg = Imu()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t0 + k * period, 10**9)
            w.write('/imu/data', msg, t0 + k * period)
    reader = subprocess.Popen(
        [sys.executable, '-c', STALLED_READER, str(t0), str(period), str(n)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    replay = None
    try:
        assert reader.stdout.readline().strip() == 'READY'
        replay = subprocess.Popen(
            [sys.executable, '-m', 'terrain_som', 'replay', str(bag)],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert reader.stdout.readline().strip() == 'FIRST'
        time.sleep(1.0)
        reader.send_signal(signal.SIGSTOP)
        time.sleep(4.0)
        reader.send_signal(signal.SIGCONT)
        out, err = replay.communicate(timeout=120)
        missed = reader.communicate(timeout=120)[0].strip().splitlines()[-1]
    finally:
        for proc in (reader, replay):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait()
    print(f'[replay] stalled reader: {out.strip()}; {missed}')
    assert replay.returncode == 0, err[-2000:]
    assert missed == 'MISSED []'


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
    mcap.write_bytes(data[: len(data) * 3 // 4])
    ref = dds_bags['reference']['costs']
    costs, _, res = dds_replay(cut, tmp_path / 'state', None, '--max-speed', returncode=1)
    assert str(mcap) in res.stderr and 'byte offset' in res.stderr, res.stderr[-2000:]
    print(
        f'[replay] DDS cut bag: {len(costs)} of {len(ref)} gait costs; '
        f'{res.stderr.strip().splitlines()[-1]}'
    )
    assert 1 <= len(costs) < len(ref)
    assert np.array_equal(costs, ref[: len(costs)])


# ------------------------------------- real robots' bags: tf, unknown types, filters, QoS

BASIC_TYPES_MSG = '\n'.join(
    f'{t} {t}_value'
    for t in (
        'bool',
        'byte',
        'char',
        'float32',
        'float64',
        'int8',
        'uint8',
        'int16',
        'uint16',
        'int32',
        'uint32',
        'int64',
        'uint64',
    )
)
TF_STEPS = 5


def _tf_records(static: bool) -> list[list]:
    """The transforms the mixed bag holds on /tf (one per step) or /tf_static (one)."""
    from terrain_som.ros.bag import TransformRecord

    if static:
        return [
            [
                TransformRecord(
                    'base_link',
                    'camera_optical',
                    10**9,
                    (0.2, 0.0, 0.3),
                    (0.5, -0.5, 0.5, -0.5),
                    True,
                )
            ]
        ]
    return [
        [
            TransformRecord(
                'odom',
                'base_link',
                10**9 + k * 10**8,
                (0.1 * k, 0.0, 0.0),
                (0.0, 0.0, 0.0, 1.0),
                False,
            )
        ]
        for k in range(TF_STEPS)
    ]


@pytest.fixture(scope='session')
def mixed_bag(tmp_path_factory) -> tuple[Path, dict[str, tuple[str, int]]]:
    """A bag as a real robot records it: tf, odometry, test_msgs, a vendor type that
    only exists as a message definition, a service event (raw CDR) and a battery topic
    under another name.  Returns (bag, {topic: (type, message count)})."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from terrain_som.ros.bag.qos import writer_qos as _qos

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(BASIC_TYPES_MSG, 'test_msgs/msg/BasicTypes'))
    ts.register(get_types_from_msg('bool contact\nfloat64 force', 'acme_msgs/msg/FootContact'))
    T = ts.types
    topics_ = {
        '/tf': ('tf2_msgs/msg/TFMessage', TF_STEPS),
        '/tf_static': ('tf2_msgs/msg/TFMessage', 1),
        '/odom': ('nav_msgs/msg/Odometry', 10),
        '/test_topic': ('test_msgs/msg/BasicTypes', 3),
        '/foot': ('acme_msgs/msg/FootContact', 4),
        '/add_two_ints/_service_event': ('example_interfaces/srv/AddTwoInts_Event', 2),
        '/robot/battery': ('sensor_msgs/msg/BatteryState', 6),
    }
    bag = tmp_path_factory.mktemp('mixed') / 'robot_bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, (msgtype, _) in topics_.items():
            kind = 'latched' if topic == '/tf_static' else 'reliable'
            if msgtype in T:
                conns[topic] = w.add_connection(
                    topic, msgtype, typestore=ts, offered_qos_profiles=[_qos(kind)]
                )
            else:  # known here only by name: definition and hash given as strings
                conns[topic] = w.add_connection(
                    topic,
                    msgtype,
                    msgdef='int64 a\nint64 b',
                    rihs01='RIHS01_' + '0' * 64,
                    offered_qos_profiles=[_qos(kind)],
                )

        def put(topic, msg, ns):
            w.write(conns[topic], ns, bytes(ts.serialize_cdr(msg, topics_[topic][0])))

        def tf_msg(records):
            return T['tf2_msgs/msg/TFMessage'](
                [
                    T['geometry_msgs/msg/TransformStamped'](
                        T['std_msgs/msg/Header'](
                            T['builtin_interfaces/msg/Time'](
                                r.stamp_ns // 10**9, r.stamp_ns % 10**9
                            ),
                            r.parent,
                        ),
                        r.child,
                        T['geometry_msgs/msg/Transform'](
                            T['geometry_msgs/msg/Vector3'](*r.translation),
                            T['geometry_msgs/msg/Quaternion'](*r.rotation),
                        ),
                    )
                    for r in records
                ]
            )

        put('/tf_static', tf_msg(_tf_records(True)[0]), 10**9)
        for k, recs in enumerate(_tf_records(False)):
            put('/tf', tf_msg(recs), 10**9 + k * 10**8)
        from rclpy.serialization import serialize_message

        for k in range(10):
            w.write(conns['/odom'], 10**9 + k * 5 * 10**7, _odom_cdr(k))
        for k in range(3):
            put(
                '/test_topic',
                T['test_msgs/msg/BasicTypes'](True, k, k, 1.5, 2.5, -k, k, -k, k, -k, k, -k, k),
                10**9 + k,
            )
        for k in range(4):
            put('/foot', T['acme_msgs/msg/FootContact'](k % 2 == 0, 10.0 * k), 10**9 + k)
        for k in range(2):
            w.write(
                conns['/add_two_ints/_service_event'], 10**9 + k, b'\x00\x01\x00\x00' + bytes(16)
            )
        from sensor_msgs.msg import BatteryState

        for k in range(6):
            w.write(
                conns['/robot/battery'],
                10**9 + k * 10**8,
                serialize_message(BatteryState(voltage=24.0, current=-0.5)),
            )
    return bag, topics_


def _odom_cdr(k: int) -> bytes:
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = 1, k * 5 * 10**7
    m.header.frame_id, m.child_frame_id = 'odom', 'base_link'
    m.pose.pose.position.x = 0.01 * k
    m.pose.pose.orientation.w = 1.0
    return bytes(serialize_message(m))


def _importable(msgtype: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(msgtype.split('/')[0]) is not None


def expected_skips(topics_: dict, into_graph: bool, exclude=()) -> dict[str, str]:
    """{topic: type} that a replay must skip with one warning each, found independently."""
    out = {}
    for topic, (msgtype, _) in topics_.items():
        if topic in exclude:
            continue
        tf_in_graph = into_graph and msgtype == 'tf2_msgs/msg/TFMessage'
        if topic.endswith('/_service_event') or not (tf_in_graph or _importable(msgtype)):
            out[topic] = msgtype
    return out


def assert_one_warning_each(warnings: list[str], skipped: dict[str, str]) -> None:
    assert len(warnings) == len(skipped), warnings
    for topic, msgtype in skipped.items():
        mine = [w for w in warnings if f'{topic!r}' in w]
        assert len(mine) == 1 and msgtype in mine[0], (topic, warnings)


def test_compile_excludes() -> None:
    from terrain_som.ros.replay.selection import compile_excludes

    ex = compile_excludes(['/tf', '/camera/.*', 'imu$'])
    assert ex('/tf') and not ex('/tf_static')  # a plain name: exactly it
    assert ex('/camera/points') and ex('/robot/camera/depth')  # a regex: searched
    assert ex('/robot/imu') and not ex('/imu/data')
    assert not compile_excludes([])('/tf')
    with pytest.raises(ValueError, match=r"'\(' is not a valid regular expression"):
        compile_excludes(['('])


def test_into_graph_reads_tf_and_skips_unknown_types(mixed_bag) -> None:
    """In-process replay: TransformRecord lists on '/tf' and '/tf_static', one warning per
    topic whose type cannot be imported, the unread topics listed, --remap, --exclude."""
    from terrain_som.ros.nodes.base import LocalBus
    from terrain_som.ros.replay.in_process import replay_into_graph

    bag, topics_ = mixed_bag
    bus = LocalBus()
    got: dict[str, list] = {'/tf': [], '/tf_static': [], '/odom': []}
    for name, seen in got.items():
        bus.subscribe(name, seen.append)
    warnings: list[str] = []
    stats = replay_into_graph(str(bag), bus, warn=warnings.append)
    assert_one_warning_each(warnings, expected_skips(topics_, into_graph=True))
    assert got['/tf'] == _tf_records(False) and got['/tf_static'] == _tf_records(True)
    assert [m.pose.pose.position.x for m in got['/odom']] == pytest.approx(
        [0.01 * k for k in range(10)]
    )
    assert stats.messages == {'/tf': TF_STEPS, '/tf_static': 1, '/odom': 10}
    assert stats.unused == ['/robot/battery']  # no node reads it
    assert set(stats.skipped) == set(expected_skips(topics_, into_graph=True))

    bus2, battery, warnings = LocalBus(), [], []
    bus2.subscribe(topics.BATTERY, battery.append)
    stats = replay_into_graph(
        str(bag),
        bus2,
        warn=warnings.append,
        remap={'/robot/battery': topics.absolute(topics.BATTERY)},
        exclude=['^/tf', '/test_topic'],
    )
    assert [b.voltage for b in battery] == [24.0] * 6
    assert (
        stats.messages == {'/odom': 10, topics.absolute(topics.BATTERY): 6} and stats.unused == []
    )
    assert_one_warning_each(
        warnings, expected_skips(topics_, into_graph=True, exclude=('/test_topic',))
    )
    stats = replay_into_graph(str(bag), LocalBus(), warn=warnings.append, topics=['/odom'])
    assert stats.messages == {'/odom': 10}


def test_dds_publishers_skips_and_qos_overrides(mixed_bag, tmp_path) -> None:
    """replay_dds: a publisher per readable topic, with the override file's QoS."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from terrain_som.ros.replay.dds import replay_dds
    from terrain_som.ros.replay.selection import load_qos_overrides

    bag, topics_ = mixed_bag
    path = tmp_path / 'overrides.yaml'
    path.write_text(
        '/odom:\n  reliability: best_effort\n  history: keep_last\n  depth: 7\n'
        '  deadline:\n    sec: 2\n    nsec: 500\n'
        '/imu/not_there:\n  reliability: reliable\n'
    )
    overrides = load_qos_overrides(path)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('replay_probe', context=context)
    warnings: list[str] = []
    try:
        stats = replay_dds(
            str(bag),
            max_speed=True,
            node=node,
            wait_subscribers=0.0,
            qos_overrides=overrides,
            warn=warnings.append,
            remap={'/robot/battery': topics.absolute(topics.BATTERY)},
        )
        skipped = expected_skips(topics_, into_graph=False)
        override_warnings = [w for w in warnings if 'QoS override' in w]
        assert len(override_warnings) == 1 and "'/imu/not_there'" in override_warnings[0]
        assert_one_warning_each([w for w in warnings if w not in override_warnings], skipped)
        played = {t: n for t, (_, n) in topics_.items() if t not in skipped}
        played[topics.absolute(topics.BATTERY)] = played.pop('/robot/battery')
        assert stats.messages == played
        (odom,) = node.get_publishers_info_by_topic('/odom')
        assert odom.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        # the graph API reports no history (rmw says UNKNOWN): ask the publisher itself
        (pub,) = [p for p in node.publishers if p.topic_name == '/odom']
        assert (pub.qos_profile.history, pub.qos_profile.depth) == (HistoryPolicy.KEEP_LAST, 7)
        (pub,) = [p for p in node.publishers if p.topic_name == topics.absolute(topics.BATTERY)]
        assert pub.qos_profile.history == HistoryPolicy.KEEP_ALL  # the lossless default
        assert odom.qos_profile.deadline.nanoseconds == 2 * 10**9 + 500
        (battery,) = node.get_publishers_info_by_topic(topics.BATTERY)
        assert battery.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        assert battery.qos_profile.durability == DurabilityPolicy.VOLATILE
        if '/tf_static' not in skipped:  # tf2_msgs installed here
            (static,) = node.get_publishers_info_by_topic('/tf_static')
            assert static.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert node.get_publishers_info_by_topic('/robot/battery') == []
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_qos_override_file_errors(tmp_path) -> None:
    from terrain_som.ros.replay.selection import load_qos_overrides

    bad = tmp_path / 'bad.yaml'
    for text, what in [
        ('/odom:\n  reliablity: reliable\n', "unknown QoS key 'reliablity'"),
        ('/odom:\n  durability: forever\n', "durability 'forever'"),
        ('/odom:\n  history: unknown\n', 'history must not be unknown'),
        ('- /odom\n', 'must map topic names'),
        ('/odom: [\n', 'cannot read QoS overrides'),
    ]:
        bad.write_text(text)
        with pytest.raises(ValueError, match=what) as err:
            load_qos_overrides(bad)
        assert str(bad) in str(err.value)
    assert load_qos_overrides(_write(tmp_path / 'empty.yaml', '')) == {}
    assert load_qos_overrides(_write(tmp_path / 'ints.yaml', '/a:\n  reliability: 2\n')) == {
        '/a': {'reliability': 'best_effort'}
    }


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _warning_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if 'warning:' in line]


@pytest.mark.parametrize('remap_style', ['one --remap', 'repeated --remap'])
def test_cli_into_graph_of_a_robot_bag(mixed_bag, tmp_path, remap_style) -> None:
    """``replay --into-graph``: exit 0, one warning per skipped topic, both --remap styles."""
    bag, topics_ = mixed_bag
    pairs = ['/robot/battery:=/battery_state', '/foot:=/feet']
    remaps = (
        ['--remap', *pairs]
        if remap_style == 'one --remap'
        else [a for p in pairs for a in ('--remap', p)]
    )
    res = cli(
        'replay',
        str(bag),
        '--into-graph',
        *remaps,
        '--ros-args',
        '-p',
        f'learner_node:state_dir:={tmp_path / "state"}',
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert_one_warning_each(_warning_lines(res.stderr), expected_skips(topics_, into_graph=True))
    m = re.search(r'replayed (\d+) messages', res.stdout)
    assert m and int(m[1]) == TF_STEPS + 1 + 10 + 6  # tf, tf_static, odom, battery
    assert 'note: no node reads' not in res.stderr


@pytest.mark.ros
def test_cli_dds_replay_of_a_robot_bag(mixed_bag, tmp_path) -> None:
    """``replay`` over DDS: exit 0, one warning per skipped topic (tf too without tf2_msgs)."""
    bag, topics_ = mixed_bag
    overrides = _write(tmp_path / 'qos.yaml', '/odom:\n  reliability: best_effort\n')
    res = cli(
        'replay',
        str(bag),
        '--max-speed',
        '--wait-for-subscribers',
        '0',
        '--qos-profile-overrides-path',
        str(overrides),
        '--exclude',
        '/foot',
    )
    assert res.returncode == 0, res.stderr[-3000:]
    skipped = expected_skips(topics_, into_graph=False, exclude=('/foot',))
    assert_one_warning_each(_warning_lines(res.stderr), skipped)
    m = re.search(r'replayed (\d+) messages', res.stdout)
    assert m and int(m[1]) == sum(
        n for t, (_, n) in topics_.items() if t not in skipped and t != '/foot'
    )
    bad = _write(tmp_path / 'bad.yaml', '/odom:\n  depth: many\n')
    res = cli('replay', str(bag), '--qos-profile-overrides-path', str(bad))
    assert res.returncode == 2 and 'depth must be' in res.stderr


@pytest.mark.ros
def test_cli_dds_replay_of_a_real_bag_with_test_msgs_and_services() -> None:
    """rosbag2's own bag with test_msgs topics and service events: all skipped, exit 0."""
    from fixtures import MISSING, fixture

    bag = fixture(
        'rosbag2',
        'jazzy',
        'rosbag2_tests',
        'resources',
        'mcap',
        'bag_with_topics_and_service_events',
    )
    if bag is None:
        pytest.skip(MISSING)
    from terrain_som.ros.bag import bag_info

    info = bag_info(bag)
    skipped = {
        t: v['type']
        for t, v in info['topics'].items()
        if t.endswith('/_service_event') or not _importable(v['type'])
    }
    assert skipped  # test_msgs is not installed here
    res = cli('replay', str(bag), '--max-speed', '--wait-for-subscribers', '0')
    assert res.returncode == 0, res.stderr[-3000:]
    assert_one_warning_each(_warning_lines(res.stderr), skipped)
    played = sum(v['count'] for t, v in info['topics'].items() if t not in skipped)
    assert re.search(rf'replayed {played} messages', res.stdout), res.stdout
