"""``terrain_som bag info``'s text (as ``ros2 bag info`` prints it) and its JSON object.

Both render a :func:`terrain_som.ros.bag.bag_info` dict; times in local time, sizes in
1024-based units, as ``ros2 bag info`` does.
"""

from __future__ import annotations

import time
from typing import Any

_IND = 19  # ros2 bag info's label column


def _size(n: int) -> str:
    """Bytes in ros2 bag info's units (1024-based; B without decimals)."""
    units = ['B', 'KiB', 'MiB', 'GiB', 'TiB']
    size, i = float(n), 0
    while size >= 1024 and i < len(units) - 1:
        size /= 1024
        i += 1
    return f'{size:.{0 if i == 0 else 1}f} {units[i]}'


def _secs(ns: int) -> str:
    s, frac = divmod(int(ns), 1_000_000_000)
    return f'{s}.{frac:09d}'


def _stamp(ns: int | None) -> str:
    if ns is None:
        return 'none (no messages)'
    tm = time.localtime(int(ns) // 1_000_000_000)
    return f'{time.strftime("%b %e %Y %H:%M:%S", tm)}.{int(ns) % 1_000_000_000:09d} ({_secs(ns)})'


def _compression(info: dict) -> str:
    mode = info['compression_mode']
    return 'none' if not mode else f'{info["compression_format"]}, {mode.upper()}'


def format_info(info: dict) -> str:
    """Format a :func:`terrain_som.ros.bag.bag_info` dict as ``terrain_som bag info`` text."""
    from terrain_som.ros.bag import is_service_event, qos_summary

    pad = ' ' * _IND
    files = info['files'] or ['']
    lines = ['', f'{"Files:":<{_IND}}{files[0]}', *(pad + f for f in files[1:])]
    version = info['version']
    lines += [
        f'{"Bag size:":<{_IND}}{_size(info["size_bytes"])}',
        f'{"Storage id:":<{_IND}}{info["storage"]}',
        f'{"Version:":<{_IND}}'
        + (f'{version} (metadata.yaml)' if version is not None else 'none (no metadata.yaml)'),
        f'{"ROS Distro:":<{_IND}}{info["ros_distro"] or "unknown"}',
        f'{"Compression:":<{_IND}}{_compression(info)}',
    ]
    start, end = info['start_ns'], info['end_ns']
    lines += [
        f'{"Duration:":<{_IND}}{_secs(0 if start is None else end - start)}s',
        f'{"Start:":<{_IND}}{_stamp(start)}',
        f'{"End:":<{_IND}}{_stamp(end)}',
        f'{"Messages:":<{_IND}}{info["message_count"]}',
    ]
    plain, services = [], []
    for name, t in info['topics'].items():
        fmt = t['serialization_format'] or 'unknown'
        qos = [qos_summary(p) for p in t['offered_qos_profiles']] or ['not recorded']
        qos_lines = [f'{pad}  Offered QoS: {q}' for q in qos]
        if is_service_event(name, t['type'] or ''):
            services.append(
                [
                    f'Service: {name[: -len("/_service_event")]} | '
                    f'Type: {t["type"][: -len("_Event")]} | Event Count: {t["count"]} '
                    f'| Serialization Format: {fmt}',
                    *qos_lines,
                ]
            )
        else:
            plain.append(
                [
                    f'Topic: {name} | Type: {t["type"]} | Count: {t["count"]} | '
                    f'Serialization Format: {fmt}',
                    *qos_lines,
                ]
            )
    head = 'Topic information: '
    if not plain:
        lines.append(head.rstrip())
    for i, (first, *rest) in enumerate(plain):
        lines += [(head if i == 0 else pad) + first, *rest]
    lines.append(f'{"Service:":<{_IND}}{len(services)}')
    for i, (first, *rest) in enumerate(services):
        lines += [
            ('Service information: ' if i == 0 else ' ' * (_IND + 2)) + first,
            *(' ' * 2 + x for x in rest),
        ]
    for i, note in enumerate(info['notes']):
        lines.append((f'{"Notes:":<{_IND}}' if i == 0 else pad) + note)
    if info['damage']:
        lines.append(f'{"Damaged:":<{_IND}}{info["damage"]}')
    return '\n'.join(lines) + '\n'


def info_json(info: dict) -> dict[str, Any]:
    """Build the ``--json`` object: one JSON-able dict, topics as a list of objects."""
    from terrain_som.ros.bag import is_service_event

    return {
        'path': info['path'],
        'storage': info['storage'],
        'version': info['version'],
        'ros_distro': info['ros_distro'],
        'compression': {'mode': info['compression_mode'], 'format': info['compression_format']},
        'files': info['files'],
        'size_bytes': info['size_bytes'],
        'start_ns': info['start_ns'],
        'end_ns': info['end_ns'],
        'duration_s': info['duration_s'],
        'messages': info['message_count'],
        'topics': [
            {
                'name': name,
                'type': t['type'],
                'count': t['count'],
                'serialization_format': t['serialization_format'],
                'qos': t['offered_qos_profiles'],
                'storage_type': t['storage_type'],
                'metadata_count': t['metadata_count'],
                'service_event': is_service_event(name, t['type'] or ''),
            }
            for name, t in info['topics'].items()
        ],
        'notes': info['notes'],
        'damage': info['damage'],
    }
