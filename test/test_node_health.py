"""Health of a node (terrain_som.ros.nodes.health) without rclpy: levels, silence, counters."""

import subprocess
import sys

import pytest

from terrain_som.ros.nodes.health import (
    ERROR,
    MIN_SILENCE_S,
    OK,
    STALE,
    STALE_S,
    WARN,
    Health,
)


def make(watched=('a', 'b')):
    lines = []
    h = Health(lines.append)
    h.watched = watched
    return h, lines


def test_health_imports_no_rclpy():
    code = (
        'import sys, terrain_som.ros.nodes.health; '
        "sys.exit(int(any(m.split('.')[0] == 'rclpy' for m in sys.modules)))"
    )
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


def test_levels_are_those_of_diagnostic_status():
    msg = pytest.importorskip('diagnostic_msgs.msg')
    for level, name in ((OK, 'OK'), (WARN, 'WARN'), (ERROR, 'ERROR'), (STALE, 'STALE')):
        assert bytes([level]) == getattr(msg.DiagnosticStatus, name)


def test_status_only_while_inactive_or_unwatched():
    h, _ = make()
    h.set_status(WARN, 'waiting')
    assert h.level(100.0, active=False) == (WARN, 'waiting')
    h.active_since = 0.0
    h.watched = ()
    assert h.level(100.0, active=True) == (WARN, 'waiting')
    h.set_status(b'\x02', 'save failed')  # DiagnosticStatus bytes
    assert h.status == (ERROR, 'save failed')


def test_stale_when_no_input_arrived_for_stale_s():
    h, _ = make()
    h.active_since = 0.0
    assert h.level(STALE_S - 1, active=True)[0] == OK  # 'no a yet' needs more than STALE_S
    level, message = h.level(STALE_S + 1, active=True)
    assert level == STALE and message.startswith('no input for a (11 s), b (11 s)')


def test_warn_names_the_silent_input_after_periods_or_min_silence():
    h, _ = make()
    h.set_status(OK, 'active')
    h.active_since = 0.0
    for t in (1.0, 1.1, 1.2, 1.3):
        h.accept('a', t)
        h.accept('b', t)
    assert h.inputs['a'][1] == pytest.approx(0.1)  # mean period [s]
    for t in (1.4, 1.5):
        h.accept('b', t)
    assert h.level(1.3 + MIN_SILENCE_S - 0.1, active=True) == (OK, 'active')
    now = 1.3 + MIN_SILENCE_S + 0.1
    level, message = h.level(now, active=True)
    assert (level, message) == (WARN, f'a silent for {now - 1.3:.1f} s (active)')  # b: 1.9 s
    assert h.counters['a.accepted'] == 4 and h.counters['b.accepted'] == 6


def test_guarded_counts_times_and_swallows_errors():
    h, lines = make()

    @h.guarded('cloud')
    def bad(x):
        raise ValueError(f'bad {x}')

    assert bad(1) is None and bad(2) is None
    assert h.counters['cloud.received'] == 2 and h.counters['cloud.error'] == 2
    assert h.timing['cloud'][0] == 2
    assert len(lines) == 1 and 'ValueError: bad 1' in lines[0]  # throttled: one line
    assert lines[0].endswith('[cloud.error: 1 so far]')


def test_values_sorted_by_kind():
    h, _ = make()
    h.counters['z'] += 1
    h.counters['a'] += 2
    h.accept('odom', 5.0)
    values = h.values(6.5)
    assert list(values)[:3] == ['a', 'odom.accepted', 'z']
    assert values['odom.age_s'] == '1.500' and values['odom.period_s'] == '0.0000'
