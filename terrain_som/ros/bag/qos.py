"""QoS profiles in bags: what the writer offers, and the readings of every metadata version.

rosbag2 writes QoS enums as integers (metadata v4-8, and in storage files) or as
lower-case strings (v9); :func:`normalize_qos` turns either into one dict of names.
"""

from __future__ import annotations

from typing import Any

import yaml

from terrain_som.ros.bag.common import INFINITE_DURATION, BagError


def writer_qos(kind: str):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    inf = QosTime(*INFINITE_DURATION)
    table = {
        'sensor': (5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
        'reliable': (10, QosReliability.RELIABLE, QosDurability.VOLATILE),
        'latched': (1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL),
    }
    if kind not in table:
        raise ValueError(f'qos must be one of {sorted(table)}, got {kind!r}')
    depth, rel, dur = table[kind]
    return Qos(
        QosHistory.KEEP_LAST, depth, rel, dur, inf, inf, QosLiveliness.AUTOMATIC, inf, False
    )


# -- QoS: rosbag2 writes enums as ints (metadata v4-8, storage) or strings (v9)

_QOS_TIMES = ('deadline', 'lifespan', 'liveliness_lease_duration')
QOS_KEYS = (
    'history',
    'depth',
    'reliability',
    'durability',
    'deadline',
    'lifespan',
    'liveliness',
    'liveliness_lease_duration',
    'avoid_ros_namespace_conventions',
)


def _qos_enums() -> dict[str, type]:
    from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability

    return {
        'history': QosHistory,
        'reliability': QosReliability,
        'durability': QosDurability,
        'liveliness': QosLiveliness,
    }


def normalize_qos(profile: dict, where: str = 'QoS profile', strict: bool = False) -> dict:
    """Normalize one QoS profile: enums as lower-case names, depth int, times {sec, nsec}.

    Enum names are rclpy's in lower case ('reliable', 'keep_last', 'transient_local').
    Enums may be ints (rosbag2 metadata v4-8 and storage) or names in any case (v9,
    ``ros2 bag play`` override files).  ``strict`` (files written by people): an unknown
    key or value raises ValueError naming ``where``; otherwise (bags) unknown values
    become 'unknown' and unknown keys are dropped.  Missing keys stay missing.
    """
    if not isinstance(profile, dict):
        raise ValueError(f'{where}: a QoS profile must be a mapping, got {profile!r}')
    out: dict[str, Any] = {}
    enums = _qos_enums()
    for key, value in profile.items():
        if key in enums:
            cls = enums[key]
            try:
                member = (
                    cls(value)
                    if isinstance(value, int) and not isinstance(value, bool)
                    else cls.__members__[str(value).upper()]
                )
                out[key] = member.name.lower()
            except (KeyError, ValueError):
                if strict:
                    names = ', '.join(m.lower() for m in cls.__members__)
                    raise ValueError(f'{where}: {key} {value!r} is not one of {names}') from None
                out[key] = 'unknown'
        elif key == 'depth':
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                if strict:
                    raise ValueError(f'{where}: depth must be an integer >= 0, got {value!r}')
                continue
            out[key] = value
        elif key in _QOS_TIMES:
            if (
                isinstance(value, dict)
                and set(value) <= {'sec', 'nsec'}
                and all(isinstance(v, int) and v >= 0 for v in value.values())
            ):
                out[key] = {'sec': int(value.get('sec', 0)), 'nsec': int(value.get('nsec', 0))}
            elif (
                strict
                and isinstance(value, (int, float))
                and not isinstance(value, bool)
                and value >= 0
            ):
                sec = int(value)
                out[key] = {'sec': sec, 'nsec': round((value - sec) * 1e9)}
            elif strict:
                raise ValueError(
                    f'{where}: {key} must be {{sec: S, nsec: N}} or seconds, got {value!r}'
                )
        elif key == 'avoid_ros_namespace_conventions':
            out[key] = bool(value)
        elif strict:
            raise ValueError(f'{where}: unknown QoS key {key!r} (known: {", ".join(QOS_KEYS)})')
    return out


def parse_offered_qos(value: Any, where: str = 'offered_qos_profiles') -> list[dict]:
    """Parse ``offered_qos_profiles`` as a bag holds it (YAML string, list, '' or None).

    Returns a list of :func:`normalize_qos` profiles, one per recorded publisher.
    """
    if value in (None, ''):
        return []
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise BagError(f'{where}: offered_qos_profiles is not YAML ({exc})') from None
        if value in (None, ''):
            return []
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        raise BagError(f'{where}: offered_qos_profiles must be a list, got {value!r}')
    try:
        return [normalize_qos(p, where) for p in value]
    except ValueError as exc:
        raise BagError(str(exc)) from None


def _qos_time(t: dict | None) -> str:
    if not t or (t['sec'] == 0 and t['nsec'] == 0):
        return 'default'
    if t['sec'] >= 2147483647:  # RMW_DURATION_INFINITE and the older DDS spellings
        return 'infinite'
    return f'{t["sec"] + t["nsec"] * 1e-9:g} s'


def qos_summary(profile: dict) -> str:
    """One line for a normalized profile: 'reliable, volatile, keep_last 10, deadline ...'."""
    hist, depth = profile.get('history', '?'), profile.get('depth')
    if hist == 'keep_last':
        hist = f'keep_last {depth}'
    elif hist != 'keep_all':
        hist = f'history {hist}' + (f' (depth {depth})' if depth else '')
    return (
        f'{profile.get("reliability", "?")}, {profile.get("durability", "?")}, {hist}, '
        f'deadline {_qos_time(profile.get("deadline"))}, '
        f'lifespan {_qos_time(profile.get("lifespan"))}, '
        f'liveliness {profile.get("liveliness", "?")} '
        f'(lease {_qos_time(profile.get("liveliness_lease_duration"))})'
    )
