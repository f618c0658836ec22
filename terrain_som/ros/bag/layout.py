"""Where a bag's storage files are, what metadata.yaml says about them, and what is refused."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path, PurePath

import yaml

from terrain_som.ros.bag.common import (
    CDR,
    NEWEST_METADATA_VERSION,
    PART_RE,
    STORAGE_SUFFIXES,
    STORAGES,
    BagError,
)
from terrain_som.ros.bag.qos import parse_offered_qos

# -- where the storage files are


@dataclass
class BagLayout:
    path: Path
    storage: str
    files: list[Path]
    metadata_file: Path | None = None
    version: int | None = None
    ros_distro: str | None = None
    compression_mode: str | None = None  # 'file' | 'message' | None
    compression_format: str | None = None
    meta_topics: dict[str, dict] = field(default_factory=dict)


def _storage_of(name: str) -> str | None:
    """'sqlite3' / 'mcap' for a storage file name (.db3, .mcap, .db3.zstd, .mcap.zstd)."""
    base = name[: -len('.zstd')] if name.endswith('.zstd') else name
    return STORAGE_SUFFIXES.get(PurePath(base).suffix)


def _split_parts(path: Path) -> list[Path]:
    """Storage files of a directory without metadata.yaml.

    One storage file is the bag.  Several are one split bag only if all are named
    ``<stem>_<N>.<ext>`` with the same stem and extension (what the recorder writes);
    they are read in the order of N.  Anything else (independent recordings side by
    side) is refused: which of them is "the bag" is not ours to guess.
    """
    files = sorted(p for p in path.iterdir() if p.is_file() and _storage_of(p.name))
    if not files:
        raise BagError(
            f'{path}: no metadata.yaml and no storage file (.mcap, .db3, or either with .zstd)'
        )
    if len(files) == 1:
        return files
    parts = [PART_RE.match(p.name) for p in files]
    if all(parts) and len({(m['stem'], m['ext']) for m in parts}) == 1:
        return sorted(files, key=lambda p: int(PART_RE.match(p.name)['n']))
    raise BagError(
        f'{path}: no metadata.yaml, and its {len(files)} storage files '
        f'({", ".join(p.name for p in files)}) are not the parts <name>_<N>.<ext> '
        f'of one split bag; give one of the files as the bag'
    )


def find_layout(path: Path) -> BagLayout:
    """Resolve a bag path: its storage files, metadata (if any) and compression."""
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if path.is_file():
        storage = _storage_of(path.name)
        if storage is None:
            raise BagError(
                f'{path}: unknown storage file (expected .mcap or .db3, '
                f'optionally .zstd-compressed)'
            )
        return BagLayout(
            path,
            storage,
            [path],
            compression_mode='file' if path.name.endswith('.zstd') else None,
            compression_format='zstd' if path.name.endswith('.zstd') else None,
        )
    meta_file = path / 'metadata.yaml'
    if not meta_file.is_file():
        files = _split_parts(path)
        zstd = any(f.name.endswith('.zstd') for f in files)
        return BagLayout(
            path,
            _storage_of(files[0].name),
            files,
            compression_mode='file' if zstd else None,
            compression_format='zstd' if zstd else None,
        )
    try:
        doc = yaml.safe_load(meta_file.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagError(f'{meta_file}: cannot read rosbag2 metadata ({exc})') from None
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{meta_file}: not rosbag2 metadata (no rosbag2_bagfile_information)')
    try:
        version = int(info.get('version'))
    except (TypeError, ValueError):
        raise BagError(f'{meta_file}: no valid metadata version') from None
    if version > NEWEST_METADATA_VERSION:
        raise BagError(
            f'{meta_file}: metadata version {version} is newer than '
            f'{NEWEST_METADATA_VERSION}, the newest this reader knows'
        )
    storage = str(info.get('storage_identifier') or '')
    if storage not in STORAGES:
        raise BagError(
            f'{meta_file}: storage {storage!r} is not supported (only {", ".join(STORAGES)})'
        )
    raw_mode = str(info.get('compression_mode') or '')
    mode = None if raw_mode.lower() in ('', 'none') else raw_mode.lower()
    fmt = str(info.get('compression_format') or '').lower() or None
    if mode not in (None, 'file', 'message'):
        raise BagError(
            f'{meta_file}: compression_mode {raw_mode!r} is not supported (FILE or MESSAGE)'
        )
    if mode and fmt != 'zstd':
        raise BagError(f'{meta_file}: compression_format {fmt!r} is not supported (only zstd)')
    files, missing = [], []
    for rel in info.get('relative_file_paths') or []:
        direct, by_name = path / str(rel), path / PurePath(str(rel)).name
        # older recorders wrote a stale '<bag name>/' prefix: resolve by file name
        file = direct if direct.is_file() else by_name
        (files if file.is_file() else missing).append(file if file.is_file() else str(rel))
    if missing:
        raise BagError(
            f'{path}: metadata.yaml lists storage files that are not there: {", ".join(missing)}'
        )
    topics: dict[str, dict] = {}
    for i, entry in enumerate(info.get('topics_with_message_count') or []):
        tm = (entry or {}).get('topic_metadata') or {}
        if not tm.get('name'):
            raise BagError(f'{meta_file}: topic entry {i} has no name')
        topics[str(tm['name'])] = {
            'type': str(tm.get('type') or ''),
            'serialization_format': str(tm.get('serialization_format') or '') or None,
            'offered_qos_profiles': parse_offered_qos(
                tm.get('offered_qos_profiles'), f'{meta_file}, topic {tm["name"]!r}'
            ),
            'count': int(entry.get('message_count') or 0),
        }
    return BagLayout(
        path,
        storage,
        files,
        meta_file,
        version,
        str(info.get('ros_distro') or '') or None,
        mode,
        fmt if mode else None,
        topics,
    )


def check_serialization(pairs: Iterable[tuple[str, str | None]], where: str) -> None:
    """Refuse any (topic, serialization format) but CDR, naming both and ``where``."""
    bad = [(t, f) for t, f in pairs if f is not None and f != CDR]
    if bad:
        which = '; '.join(f'topic {t!r} has serialization format {f!r}' for t, f in bad)
        raise BagError(f'{where}: {which}; only {CDR!r} can be read')


# -- the storage files (own MCAP scanner and sqlite3 queries: damage-tolerant)
