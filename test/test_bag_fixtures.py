"""The bag reader and ``terrain_som bag info`` on every real rosbag2 bag of the fixtures.

The fixtures (../shared/fixtures/rosbag2, see its README) are the test resources of
ros2/rosbag2 from dashing to jazzy: metadata versions 1-8, three sqlite3 schema
generations, MCAP from the C++ plugin and the mcap Go tool, split bags, zstd FILE and
MESSAGE compression, empty bags, service events, a 'wrong_format' serialization.

The expected numbers are established here, independently of terrain_som.ros.bag: per
storage file with the standard library's sqlite3 (COUNT(*) per topic) or rosbags' own
MCAP reader, after decompressing ``.zstd`` files with backports.zstd.  Where
metadata.yaml exists its counts are compared with those (and a disagreement must be
reported as a note by bag_info).
"""

from __future__ import annotations

import json
import re
import shutil
import sqlite3
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path, PurePath

import pytest
import yaml
from fixtures import MISSING, fixture

from terrain_som.ros.bag import BagDamagedError, BagError, bag_info, iter_bag

ROOT = fixture('rosbag2')
_STORAGE = re.compile(r'\.(db3|mcap)(\.zstd)?$')
_PART = re.compile(r'^(.+)_(\d+)(\.(?:db3|mcap)(?:\.zstd)?)$')


def _is_storage(p: Path) -> bool:
    return p.is_file() and bool(_STORAGE.search(p.name))


def _one_split_bag(files: list[Path]) -> bool:
    """The recorder's split naming: <stem>_<N>.<ext>, one stem and extension."""
    parts = [_PART.match(f.name) for f in files]
    return len(files) == 1 or (all(parts) and len({(m[1], m[3]) for m in parts}) == 1)


def _collect() -> tuple[list[Path], list[Path]]:
    """(bags, directories of unrelated storage files) under the fixtures, at import time.

    A bag is a directory with metadata.yaml, a directory of one split bag without it, or
    one storage file of a directory that holds several unrelated ones.
    """
    if ROOT is None:
        return [], []
    bags, mixed = [], []
    dirs = sorted(
        {p.parent for p in ROOT.rglob('*') if p.name == 'metadata.yaml' or _is_storage(p)}
    )
    for d in dirs:
        files = sorted(p for p in d.iterdir() if _is_storage(p))
        if (d / 'metadata.yaml').is_file() or _one_split_bag(files):
            bags.append(d)
        else:
            mixed.append(d)
            bags.extend(files)
    return bags, mixed


BAGS, MIXED = _collect()


def _params(paths: list[Path]) -> list:
    if ROOT is None:
        return [pytest.param(None, marks=pytest.mark.skip(reason=MISSING))]
    return [pytest.param(p, id=str(p.relative_to(ROOT))) for p in paths]


@dataclass
class Expected:
    """What a bag holds, established without terrain_som."""

    meta: dict | None = None
    missing: list[str] = field(default_factory=list)
    counts: Counter = field(default_factory=Counter)  # declared topics, 0 included
    formats: dict[str, str] = field(default_factory=dict)  # storage serialization formats
    stamps: list[int] = field(default_factory=list)

    @property
    def nonzero(self) -> dict[str, int]:
        return {t: n for t, n in self.counts.items() if n}


def _zstd():
    if sys.version_info >= (3, 14):
        from compression import zstd
    else:
        from backports import zstd
    return zstd


def _plain(file: Path, tmp: Path) -> Path:
    if not file.name.endswith('.zstd'):
        return file
    out = tmp / file.name[: -len('.zstd')]
    with file.open('rb') as src, _zstd().open(src, 'rb') as inp, out.open('wb') as dst:
        shutil.copyfileobj(inp, dst)
    return out


def _count_file(file: Path, exp: Expected) -> None:
    if file.suffix == '.db3':
        con = sqlite3.connect(f'file:{file}?immutable=1', uri=True)
        try:
            cols = {r[1] for r in con.execute('PRAGMA table_info(topics)')}
            for name, fmt, n in con.execute(
                'SELECT t.name, t.serialization_format, count(m.id) FROM topics t '
                'LEFT JOIN messages m ON m.topic_id = t.id GROUP BY t.id'
            ):
                assert 'serialization_format' in cols
                exp.counts[name] += n
                exp.formats.setdefault(name, fmt)
            exp.stamps += [r[0] for r in con.execute('SELECT timestamp FROM messages')]
        finally:
            con.close()
        return
    from rosbags.rosbag2 import Reader

    with Reader(file) as r:
        for conn in r.connections:
            exp.counts[conn.topic] += 0
            exp.formats.setdefault(conn.topic, conn.ext.serialization_format)
        for conn, ts, _ in r.messages():
            exp.counts[conn.topic] += 1
            exp.stamps.append(ts)


def expected(bag: Path, tmp: Path) -> Expected:
    exp = Expected()
    if bag.is_file():
        files = [bag]
    elif (bag / 'metadata.yaml').is_file():
        exp.meta = yaml.safe_load((bag / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information'
        ]
        files = [bag / PurePath(x).name for x in exp.meta['relative_file_paths']]
        exp.missing = [f.name for f in files if not f.exists()]
        if exp.missing:
            return exp
    else:
        files = sorted(
            (p for p in bag.iterdir() if _is_storage(p)),
            key=lambda p: int(_PART.match(p.name)[2]) if _PART.match(p.name) else 0,
        )
    for f in files:
        _count_file(_plain(f, tmp), exp)
    return exp


def _meta_topics(meta: dict) -> dict[str, dict]:
    return {
        t['topic_metadata']['name']: {**t['topic_metadata'], 'count': t['message_count']}
        for t in meta.get('topics_with_message_count') or []
    }


def _refused_formats(exp: Expected) -> dict[str, str]:
    """Non-CDR topics: metadata.yaml's format wins over the storage's."""
    meta = _meta_topics(exp.meta) if exp.meta else {}
    fmts = {**exp.formats, **{t: m['serialization_format'] for t, m in meta.items()}}
    return {t: f for t, f in fmts.items() if f != 'cdr'}


_TYPESTORE = None


def _decode(msgtype: str, data: bytes):
    global _TYPESTORE
    from rosbags.typesys import Stores, get_typestore

    _TYPESTORE = _TYPESTORE or get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE.deserialize_cdr(data, msgtype)


def _info_json(bag: Path, capsys) -> tuple[int, dict]:
    from terrain_som.cli.bag import main

    capsys.readouterr()
    rc = main(['info', str(bag), '--json'])
    return rc, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize('bag', _params(BAGS))
def test_every_fixture_bag(bag: Path, tmp_path: Path, capsys) -> None:
    """iter_bag, bag_info and ``bag info --json`` give the counts the storage holds."""
    exp = expected(bag, tmp_path)
    if exp.missing:  # reindex_test_bags/target_metadata: metadata only
        for read in (lambda: list(iter_bag(bag)), lambda: bag_info(bag)):
            with pytest.raises(BagError, match='not there') as err:
                read()
            assert all(name in str(err.value) for name in exp.missing)
        assert _info_json_rc(bag) == 1
        return
    refused = _refused_formats(exp)
    if refused:  # the wrong_rmw_test bags
        with pytest.raises(BagError) as err:
            next(iter_bag(bag))
        for topic, fmt in refused.items():
            if exp.meta is None or topic in _meta_topics(exp.meta):
                assert f'{topic!r} has serialization format {fmt!r}' in str(err.value)
    else:
        got: Counter = Counter()
        for m in iter_bag(bag):
            # plain CDR after FILE / MESSAGE decompression: encapsulation 00 0x, options 0
            assert m.rawdata[0] == 0 and m.rawdata[1] <= 3, (m.topic, m.rawdata[:4])
            if m.msgtype in ('std_msgs/msg/String', 'rcl_interfaces/msg/Log'):
                _decode(m.msgtype, m.rawdata)
            got[m.topic] += 1
        assert dict(got) == exp.nonzero
    info = bag_info(bag)
    assert {t: info['topics'][t]['count'] for t in exp.counts} == dict(exp.counts)
    assert info['message_count'] == sum(exp.counts.values())
    assert info['start_ns'] == (min(exp.stamps) if exp.stamps else None)
    assert info['end_ns'] == (max(exp.stamps) if exp.stamps else None)
    count_notes = [n for n in info['notes'] if 'metadata.yaml counts' in n]
    if exp.meta is not None:
        assert info['version'] == exp.meta['version']
        assert info['storage'] == exp.meta['storage_identifier']
        disagree = {
            t for t, m in _meta_topics(exp.meta).items() if m['count'] != exp.counts.get(t, 0)
        }
        assert {n.split(':')[0] for n in count_notes} == disagree
        assert list(info['topics'])[: len(_meta_topics(exp.meta))] == list(_meta_topics(exp.meta))
    else:
        assert info['version'] is None and not count_notes
        assert info['storage'] == (
            'mcap'
            if '.mcap'
            in (bag if bag.is_file() else next(p for p in bag.iterdir() if _is_storage(p))).name
            else 'sqlite3'
        )
    assert any('cannot be replayed' in n for n in info['notes']) == bool(refused)
    rc, js = _info_json(bag, capsys)
    assert rc == 0
    assert js['messages'] == sum(exp.counts.values())
    assert {t['name']: t['count'] for t in js['topics'] if t['name'] in exp.counts} == dict(
        exp.counts
    )
    assert js['storage'] == info['storage'] and js['version'] == info['version']
    span = (max(exp.stamps) - min(exp.stamps)) * 1e-9 if exp.stamps else 0.0
    assert js['duration_s'] == pytest.approx(span, abs=1e-9)
    for t in js['topics']:
        assert set(t) >= {'name', 'type', 'count', 'serialization_format', 'qos'}


def _info_json_rc(bag: Path) -> int:
    from terrain_som.cli.bag import main

    return main(['info', str(bag), '--json'])


@pytest.mark.parametrize('folder', _params(MIXED))
def test_folder_of_unrelated_storage_files_is_refused(folder: Path) -> None:
    """No metadata.yaml and files that are not <stem>_<N> parts: refused, files named."""
    files = [p.name for p in folder.iterdir() if _is_storage(p)]
    with pytest.raises(BagError, match='not the parts') as err:
        next(iter_bag(folder))
    assert all(f in str(err.value) for f in files)


def _need(*parts: str) -> Path:
    path = fixture('rosbag2', *parts)
    if path is None:
        pytest.skip(MISSING)
    return path


def test_fixture_coverage() -> None:
    """The collection above really holds the kinds of bag the reader must handle."""
    if ROOT is None:
        pytest.skip(MISSING)
    versions = set()
    for b in BAGS:
        if b.is_dir() and (b / 'metadata.yaml').is_file():
            versions.add(
                yaml.safe_load((b / 'metadata.yaml').read_text())['rosbag2_bagfile_information'][
                    'version'
                ]
            )
    assert versions >= {1, 4, 5, 6, 7, 8}
    names = {p.name for b in BAGS for p in ([b] if b.is_file() else b.iterdir())}
    assert any(n.endswith('.db3.zstd') for n in names)
    assert any(n.endswith('.mcap') for n in names)
    assert len(BAGS) >= 50 and MIXED


def test_metadata_serialization_format_takes_precedence(tmp_path: Path) -> None:
    """Storage says 'wrong_format', metadata.yaml says cdr: read (and the reverse refused)."""
    src = _need('jazzy', 'rosbag2_tests', 'resources', 'mcap', 'wrong_rmw_test')
    bag = tmp_path / 'bag'
    shutil.copytree(src, bag)
    (bag / 'metadata.yaml').chmod(0o644)
    meta = (bag / 'metadata.yaml').read_text()
    assert 'wrong_format' in meta
    (bag / 'metadata.yaml').write_text(meta.replace('wrong_format', 'cdr'))
    exp = expected(bag, tmp_path)
    assert set(exp.formats.values()) == {'wrong_format'}  # the storage's own claim
    assert Counter(m.topic for m in iter_bag(bag)) == exp.nonzero
    (mcap,) = bag.glob('*.mcap')
    with pytest.raises(
        BagError,
        match=r"'/test_topic' has serialization format "
        r"'wrong_format'",
    ) as err:
        next(iter_bag(mcap))  # the file alone: storage rules
    assert str(mcap) in str(err.value)
    src = _need('humble', 'rosbag2_tests', 'resources', 'wrong_rmw_test')
    assert set(expected(src, tmp_path).formats.values()) == {'cdr'}
    with pytest.raises(BagError, match='metadata.yaml'):
        next(iter_bag(src))


def _top_level_records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of an MCAP file's top-level records, up to the footer."""
    import struct

    off, out = 8, []
    while off + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, off)
        out.append((op, off, length))
        off += 9 + length
        if op == 0x02:
            break
    return out


@pytest.mark.parametrize('where', ['inside the chunk', 'after the chunk'])
def test_truncated_real_mcap_names_the_offset(tmp_path: Path, where: str) -> None:
    """A real MCAP of the mcap Go tool (one zstd chunk) cut short.

    Cut inside its chunk: no message, the error names the chunk's offset.  Cut after it
    (summary lost): every message of the chunk, then the error.
    """
    full = _need('jazzy', 'rosbag2_py', 'test', 'resources', 'mcap', 'wbag', 'wbag_0.mcap')
    from rosbags.rosbag2 import Reader

    with Reader(full) as r:
        ref = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    data = full.read_bytes()
    chunks = [(off, n) for op, off, n in _top_level_records(data) if op == 0x06]
    assert len(chunks) == 1
    off, n = chunks[0]
    cut = tmp_path / full.name
    cut.write_bytes(data[: off + n // 2] if where == 'inside the chunk' else data[: off + 9 + n])
    got = []
    with pytest.raises(BagDamagedError) as err:
        for m in iter_bag(cut):
            got.append((m.topic, m.stamp_ns, m.rawdata))
    assert str(cut) in str(err.value) and 'byte offset' in str(err.value)
    if where == 'inside the chunk':
        assert got == [] and f'at byte offset {off} ' in str(err.value)
    else:
        assert got == ref and 'without an MCAP footer' in str(err.value)
    info = bag_info(cut, tolerant=True)
    assert info['message_count'] == len(got) and 'byte offset' in info['damage']


def test_truncated_file_compressed_db3_names_the_zstd_file(tmp_path: Path) -> None:
    """A cut .db3.zstd (FILE compression): refused naming the compressed file."""
    src = _need('assembled', 'humble_reindex_file_compression', 'file_compression_0.db3.zstd')
    cut = tmp_path / src.name
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagDamagedError) as err:
        list(iter_bag(cut))
    assert str(cut) in str(err.value) and 'zstd' in str(err.value)


def test_bag_info_text_of_a_real_bag(capsys) -> None:
    """The ros2-bag-info layout with the extra lines, for jazzy's sqlite3 cdr_test."""
    bag = _need('jazzy', 'rosbag2_tests', 'resources', 'sqlite3', 'cdr_test')
    from terrain_som.cli.bag import main

    assert main(['info', str(bag)]) == 0
    out = capsys.readouterr().out
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    start = meta['starting_time']['nanoseconds_since_epoch']
    dur = meta['duration']['nanoseconds']
    assert re.search(r'^Files: {13}cdr_test_0\.db3$', out, re.M)
    assert re.search(r'^Storage id: {8}sqlite3$', out, re.M)
    assert re.search(r'^Version: {11}7 \(metadata\.yaml\)$', out, re.M)
    assert re.search(r'^Compression: {7}none$', out, re.M)
    assert f'Duration:          {dur // 10**9}.{dur % 10**9:09d}s' in out
    assert f'({start // 10**9}.{start % 10**9:09d})' in out
    assert re.search(r'^Messages: {10}7$', out, re.M)
    for name, t in _meta_topics(meta).items():
        assert (
            f'Topic: {name} | Type: {t["type"]} | Count: {t["count"]} | Serialization Format: cdr'
        ) in out
    assert out.count('Offered QoS: reliable, transient_local') == 2


def test_bag_info_lists_service_events_apart(capsys) -> None:
    bag = _need(
        'jazzy', 'rosbag2_tests', 'resources', 'mcap', 'bag_with_topics_and_service_events'
    )
    from terrain_som.cli.bag import main

    assert main(['info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert re.search(r'^Service: {11}2$', out, re.M)
    assert 'Service: /test_service1 | Type: test_msgs/srv/BasicTypes | Event Count: 4' in out
    assert 'Topic: /test_service1' not in out
    rc, js = _info_json(bag, capsys)
    assert rc == 0
    assert {t['name'] for t in js['topics'] if t['service_event']} == {
        '/test_service1/_service_event',
        '/test_service2/_service_event',
    }


def test_bag_info_cli_exit_status(tmp_path: Path, capsys) -> None:
    """1 for a bag that cannot be read (reason on stderr), 2 for a usage error."""
    from terrain_som.cli.bag import main

    assert main(['info', str(tmp_path / 'none')]) == 1
    assert 'no such bag' in capsys.readouterr().err
    assert main([]) == 2
    with pytest.raises(SystemExit) as exc:
        main(['info'])
    assert exc.value.code == 2


def test_bag_verb_is_in_the_dispatcher() -> None:
    from terrain_som import cli

    assert cli.COMMANDS['bag'][0] == 'terrain_som.cli.bag'
