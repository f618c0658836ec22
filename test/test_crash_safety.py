"""Crash safety of the learner node: SIGKILL at random moments while it learns from a bag.

A child process runs feature_node, proprioception_node and learner_node on a LocalBus and
replays a small simulated yard bag into them (deterministic, as ``terrain_som replay
--into-graph``), printing ``ACK n`` after each acknowledged store (trail fsync'ed, model
saved).  The parent SIGKILLs it at seeded random moments (a random delay, right after an
acknowledgement, or as a background refit starts) at least 20 times and restarts it on the
same state directory.  A restart replays the bag from the start; gait cycles already in the
trail are de-duplicated by their end stamp (a cycle whose stamp is the trail's last one
stores, once the learner has paired it, only the descriptors missing from the trail, so
a torn batch is completed).  At the
end the trail must equal the uninterrupted run's, and the model must equal
learning.reconstruct(trail) (and the uninterrupted run's model) once no refit is pending.
"""

import os
import queue
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from terrain_som.core.descriptor import get_profile
from terrain_som.core.learning import reconstruct
from terrain_som.core.learning.trail import TrailStore
from terrain_som.core.som.scaled import som_class_for
from terrain_som.ros.params import default_descriptor

pytestmark = pytest.mark.ros
REPO = Path(__file__).resolve().parent.parent
KILLS = 20
LEARNING = dict(min_samples=10, retrain_every=10, epochs=300, seed=0)
#: the child runs the nodes' default descriptor profile (config/terrain_som.yaml)
PROFILE = get_profile(default_descriptor())
SelfOrganizingMap = som_class_for(PROFILE)

CHILD = textwrap.dedent("""
    import sys

    import numpy as np
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros import topics
    from terrain_som.ros.conversions import stamp_to_seconds
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.nodes.learner_node import LearnerNode
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
    from terrain_som.ros.replay.in_process import replay_into_graph

    bag, state = sys.argv[1], sys.argv[2]
    params = [Parameter('state_dir', value=state), Parameter('min_samples', value=10),
              Parameter('retrain_every', value=10), Parameter('epochs', value=300),
              Parameter('seed', value=0)]
    rclpy.init(args=['crash_child'])
    bus = LocalBus()
    nodes = [FeatureNode(bus=bus), ProprioceptionNode(bus=bus),
             LearnerNode(bus=bus, parameter_overrides=params)]
    node = nodes[2]
    learner = node.learner
    stamps, _ = learner.trail()
    last = float(stamps[-1]) if len(stamps) else float('-inf')
    n_last = int(np.sum(stamps == last))
    print('START', len(stamps), flush=True)
    callbacks = bus.callbacks[topics.absolute(topics.GAIT_COSTS)]
    store = callbacks[0]

    def dedup(msg):  # cycles already in the trail are not paired again
        if stamp_to_seconds(msg.header.stamp) >= last:
            store(msg)
    callbacks[0] = dedup
    store_cycle = learner._store_cycle

    def complete(start, end, X):  # the batch being stored when killed: complete it
        if end > last:
            store_cycle(start, end, X)
        elif end == last and len(X) > n_last:
            learner.add_descriptors(np.full(len(X) - n_last, end), X[n_last:])
    learner._store_cycle = complete
    names = {'stored': 'ACK', 'refit_started': 'REFIT', 'refit_done': 'REFIT_DONE'}
    learner.on_event = lambda name, info: name in names and print(
        names[name], info.get('n_samples', info.get('target')), flush=True)
    replay_into_graph(bag, bus)
    learner.wait_for_refit()
    for n in reversed(nodes):
        getattr(n, 'close', lambda: None)()
        n.destroy_node()
    print('DONE', learner.n_samples, flush=True)
    rclpy.shutdown()
""")


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    from terrain_som.ros.simulate import write_yard_bag

    path = tmp_path_factory.mktemp('crash') / 'yard'
    write_yard_bag(path, seed=0, duration_s=60.0)
    return path


def _spawn(script: Path, bag: Path, state: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED='1')
    return subprocess.Popen(
        [sys.executable, str(script), str(bag), str(state)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=REPO,
    )


def _run(script, bag, state, policy=None, rng=None) -> dict:
    """Run the child once; kill it by ``policy`` (None: to the end). Returns what it said."""
    proc = _spawn(script, bag, state)
    out = {
        'start': None,
        'acked': [],
        'killed': False,
        'done': None,
        'refits': 0,
        'in_refit': False,
    }
    t0 = time.monotonic()
    # every policy falls back to a random delay (once the trail is complete no
    # acknowledgement or refit comes: the kill then lands in start-up or replay)
    deadline = t0 + (rng.uniform(0.3, 2.0) if policy in ('delay', 'ack') else 1e9)
    nth = rng.randint(1, 2) if policy == 'ack' else 0
    running = False
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(
        target=lambda: [lines.put(x) for x in proc.stdout] + [lines.put(None)], daemon=True
    )
    reader.start()
    try:
        while True:
            timeout = deadline - time.monotonic()
            if timeout <= 0:
                proc.send_signal(signal.SIGKILL)
                out['killed'] = True
                out['in_refit'] = running
                break
            try:
                line = lines.get(timeout=min(timeout, 60.0))
            except queue.Empty:
                continue
            if line is None:
                break
            word, value = line.split()
            if word == 'START':
                out['start'] = int(value)
            elif word == 'ACK':
                out['acked'].append(int(value))
                if policy == 'ack' and len(out['acked']) == nth:
                    deadline = time.monotonic() + rng.uniform(0.0, 0.02)
            elif word == 'REFIT_DONE':
                running = False
            elif word == 'REFIT':
                running = True
                out['refits'] += 1
                if policy == 'refit':
                    deadline = time.monotonic() + rng.uniform(0.0, 0.01)
            elif word == 'DONE':
                out['done'] = int(value)
    finally:
        if proc.poll() is None and not out['killed']:
            proc.kill()
        proc.wait(30)
    if out['killed']:
        assert proc.returncode == -signal.SIGKILL
    else:
        assert proc.returncode == 0, 'the child failed'
    return out


def _load_trail(state: Path):
    with TrailStore(state / 'trail.bin', dim=PROFILE.dim) as trail:
        assert trail.recovered is None
        return trail.load()


@pytest.mark.timeout(600)
def test_sigkill_during_learning_loses_nothing_acknowledged(tmp_path, bag):
    script = tmp_path / 'child.py'
    script.write_text(CHILD)
    ref_state = tmp_path / 'reference'
    ref = _run(script, bag, ref_state)
    # a refit skips to the latest refit point: since it also clusters the terrain types
    # (about 1 s) the uninterrupted run reaches two or three of them
    assert ref['start'] == 0 and ref['done'] >= 40 and ref['refits'] >= 2
    ref_model = SelfOrganizingMap.load(ref_state / 'model.npz')

    state = tmp_path / 'killed'
    rng = random.Random(20240607)
    kills, acked, runs, interrupted_refits = 0, 0, 0, 0
    while kills < KILLS:
        # 'refit' waits for a refit to start, so only while the trail is incomplete
        choices = ['delay', 'ack', 'ack', 'refit'] if acked < ref['done'] else ['delay']
        policy = rng.choice(choices)
        out = _run(script, bag, state, policy, rng)
        runs += 1
        if out['start'] is not None:
            assert out['start'] >= acked  # every acknowledged descriptor survived
        if out['acked']:
            acked = max(acked, max(out['acked']))
        if out['killed']:
            kills += 1
            interrupted_refits += out['in_refit']
        if (state / 'model.npz').exists():  # the model file always loads
            SelfOrganizingMap.load(state / 'model.npz')
        assert runs < 2 * KILLS, 'too many runs finished before their kill'
    final = _run(script, bag, state)
    assert final['start'] >= acked and final['done'] == ref['done']
    assert interrupted_refits >= 1
    # the same trail as the uninterrupted run, and the model the trail gives
    model = SelfOrganizingMap.load(state / 'model.npz')
    stamps, T = _load_trail(state)
    ref_stamps, ref_T = _load_trail(ref_state)
    np.testing.assert_array_equal(stamps, ref_stamps)
    np.testing.assert_array_equal(T, ref_T)
    expected = reconstruct(T, profile=PROFILE, **LEARNING)
    np.testing.assert_array_equal(model.prototypes, expected.prototypes)
    assert model.n_samples_seen_ == expected.n_samples_seen_
    np.testing.assert_array_equal(model.prototypes, ref_model.prototypes)
    from test_reliability import record_figure

    record_figure(
        'kills',
        {
            'kills': kills,
            'runs': runs,
            'during_refit': interrupted_refits,
            'descriptors': len(T),
            'lost': 0,
        },
    )
    print(
        f'\n{kills} kills in {runs} runs, {interrupted_refits} during a refit, '
        f'{len(T)} descriptors'
    )
