"""Reading storage files record by record: the damage-tolerant MCAP scanner and sqlite3 queries.

Everything before a truncation or corruption is yielded; then
:class:`~terrain_som.ros.bag.common.BagDamagedError` names the file and the byte offset
(MCAP) or the message index (sqlite3).  zstd FILE compression is undone into a temporary
file, MESSAGE compression per payload, with the zstd module rosbags itself uses.
"""

from __future__ import annotations

import io
import sqlite3
import struct
import tempfile
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

from terrain_som.ros.bag.common import (
    CDR,
    MCAP_MAGIC,
    STORAGE_SUFFIXES,
    BagDamagedError,
    BagError,
    TopicDeclaration,
    zstd_module,
)


def _u16(b: bytes, o: int) -> tuple[int, int]:
    return struct.unpack_from('<H', b, o)[0], o + 2


def _u32(b: bytes, o: int) -> tuple[int, int]:
    return struct.unpack_from('<I', b, o)[0], o + 4


def _str(b: bytes, o: int) -> tuple[str, int]:
    n, o = _u32(b, o)
    if o + n > len(b):
        raise struct.error('string runs past its record')
    return b[o : o + n].decode(), o + n


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        return zstd_module().decompress(data)
    if compression == 'lz4':
        from lz4.frame import decompress

        return decompress(data)
    raise BagError(f'unsupported MCAP chunk compression {compression!r}')


class _McapScan:
    """Linear MCAP record scanner that keeps schemas and channels as it goes.

    ``on_channel(TopicDeclaration)`` is called once per channel, before its messages.
    """

    def __init__(
        self,
        file: Path,
        label: str | None = None,
        on_channel: Callable[[TopicDeclaration], None] | None = None,
    ) -> None:
        self.file = file
        self.label = label or str(file)
        self.on_channel = on_channel
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str, str]] = {}  # id -> topic, type, qos
        self.count = 0

    def _fail(self, offset: int, why: str) -> BagError:
        return BagDamagedError(
            f'{self.label}: {why} at byte offset {offset} (after {self.count} messages)'
        )

    def _records(self, stream, base: int, end: int | None) -> Iterator[tuple[int, int, bytes]]:
        while True:
            off = base + stream.tell()
            if end is not None and stream.tell() >= end:
                return
            head = stream.read(9)
            if not head:
                if end is None:
                    raise self._fail(off, 'file ends without an MCAP footer (truncated)')
                return
            if len(head) < 9:
                raise self._fail(off, 'truncated record header')
            op, length = struct.unpack('<BQ', head)
            body = stream.read(length)
            if len(body) < length:
                raise self._fail(
                    off, f'truncated record (opcode 0x{op:02x}, {len(body)} of {length} bytes)'
                )
            yield off, op, body

    def _handle(self, off: int, op: int, body: bytes) -> Iterator[tuple[int, int, bytes]]:
        try:
            if op == 0x03:  # Schema
                sid, o = _u16(body, 0)
                name, o = _str(body, o)
                self.schemas[sid] = name
            elif op == 0x04:  # Channel
                cid, o = _u16(body, 0)
                sid, o = _u16(body, o)
                topic, o = _str(body, o)
                encoding, o = _str(body, o)
                mlen, o = _u32(body, o)
                meta, end = {}, o + mlen
                while o < end:
                    k, o = _str(body, o)
                    v, o = _str(body, o)
                    meta[k] = v
                if cid not in self.channels:  # the summary repeats them
                    decl = TopicDeclaration(
                        topic,
                        self.schemas.get(sid, ''),
                        encoding,
                        meta.get('offered_qos_profiles', ''),
                    )
                    self.channels[cid] = (topic, decl.msgtype, decl.qos)
                    if self.on_channel is not None:
                        self.on_channel(decl)
            elif op == 0x05:  # Message
                cid, log_time = struct.unpack_from('<H4xQ', body, 0)
                if cid not in self.channels:
                    raise BagDamagedError(
                        f'{self.label}: message on unknown channel {cid} at '
                        f'byte offset {off} (after {self.count} messages)'
                    )
                yield cid, log_time, body[22:]
            elif op == 0x06:  # Chunk
                _, _, usize, crc = struct.unpack_from('<QQQI', body, 0)
                comp, o = _str(body, 28)
                rlen = struct.unpack_from('<Q', body, o)[0]
                data = body[o + 8 : o + 8 + rlen]
                if len(data) != rlen:
                    raise self._fail(off, 'truncated chunk')
                try:
                    raw = _decompress(data, comp, usize)
                except BagError:
                    raise
                except Exception as exc:
                    raise self._fail(off, f'corrupted chunk ({exc})') from None
                if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
                    raise self._fail(off, 'chunk CRC or size mismatch (corrupted)')
                sub = io.BytesIO(raw)
                for _soff, sop, sbody in self._records(sub, off, len(raw)):
                    yield from self._handle(off, sop, sbody)
        except struct.error as exc:
            raise self._fail(off, f'malformed record 0x{op:02x} ({exc})') from None

    def messages(self) -> Iterator[tuple[str, str, int, bytes, str]]:
        """Yield (topic, type, log_time, data, qos) until the footer; raise BagError on damage."""
        with self.file.open('rb') as f:
            if f.read(8) != MCAP_MAGIC:
                raise BagDamagedError(
                    f'{self.label}: not an MCAP file (bad magic) at byte offset 0'
                )
            for off, op, body in self._records(f, 0, None):
                if op == 0x02:  # Footer
                    return
                for cid, t, data in self._handle(off, op, body):
                    topic, mtype, qos = self.channels[cid]
                    self.count += 1
                    yield topic, mtype, t, data, qos


def _sqlite_connect(file: Path, label: str) -> sqlite3.Connection:
    """Open read-only; a WAL bag whose -shm cannot be written is opened immutable."""
    last: Exception | None = None
    for query in ('mode=ro', 'immutable=1'):
        con = None
        try:
            con = sqlite3.connect(f'{file.resolve().as_uri()}?{query}', uri=True)
            con.execute('SELECT count(*) FROM sqlite_master').fetchone()
            return con
        except sqlite3.OperationalError as exc:
            last = exc
        except sqlite3.DatabaseError as exc:
            raise BagDamagedError(
                f'{label}: corrupted sqlite3 storage at message index 0 ({exc})'
            ) from None
        if con is not None:
            con.close()
    raise BagError(f'{label}: cannot open sqlite3 storage ({last})')


def _sqlite_messages(
    file: Path,
    label: str | None = None,
    on_topic: Callable[[TopicDeclaration], None] | None = None,
) -> Iterator[tuple[str, str, int, bytes, str]]:
    """Yield (topic, type, stamp, data, qos) in message id order; every schema generation."""
    label = label or str(file)
    count = 0
    con = _sqlite_connect(file, label)
    try:
        try:
            tables = {
                r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
            }
            if not {'topics', 'messages'} <= tables:
                raise BagError(
                    f'{label}: not a rosbag2 sqlite3 storage (no topics and messages tables)'
                )
            cols = {r[1] for r in con.execute('PRAGMA table_info(topics)')}
            fcol = 'serialization_format' if 'serialization_format' in cols else 'NULL'
            qcol = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
            topics = {
                r[0]: (r[1], r[2], r[3], r[4] or '')
                for r in con.execute(
                    f'SELECT id, name, type, {fcol}, {qcol} FROM topics ORDER BY id'
                )
            }
            if on_topic is not None:
                for name, mtype, fmt, qos in topics.values():
                    on_topic(TopicDeclaration(name, mtype, fmt or CDR, qos))
            cur = con.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY id')
            for tid, ts, data in cur:
                if tid not in topics:
                    raise BagDamagedError(
                        f'{label}: message index {count} refers to unknown '
                        f'topic id {tid} (corrupted)'
                    )
                name, mtype, _, qos = topics[tid]
                yield name, mtype, int(ts), bytes(data), qos
                count += 1
        except sqlite3.DatabaseError as exc:
            raise BagDamagedError(
                f'{label}: corrupted sqlite3 storage at message index {count} ({exc})'
            ) from None
    finally:
        con.close()


def _decompress_file(src: Path, dst: Path) -> str | None:
    """Stream-decompress the zstd file ``src`` (FILE compression) into ``dst``.

    Returns None, or what broke the stream (``dst`` then holds what came before it).
    """
    zstd = zstd_module()
    try:
        with src.open('rb') as raw, zstd.open(raw, 'rb') as inp, dst.open('wb') as out:
            while chunk := inp.read(1 << 20):
                out.write(chunk)
    except (zstd.ZstdError, EOFError, OSError) as exc:
        return f'{type(exc).__name__}: {exc}'
    return None


def _plain_records(file: Path, label: str, on_topic) -> Iterator[tuple]:
    storage = STORAGE_SUFFIXES.get(file.suffix)
    if storage == 'mcap':
        return _McapScan(file, label, on_topic).messages()
    if storage == 'sqlite3':
        return _sqlite_messages(file, label, on_topic)
    raise BagError(f'{label}: unknown storage (expected .mcap or .db3, optionally .zstd)')


def file_records(file: Path, on_topic) -> Iterator[tuple[str, int, tuple]]:
    """(label, index in the file, (topic, type, stamp, data, qos)) of one storage file.

    A ``.zstd`` file is decompressed into a temporary directory first (disk use: its
    uncompressed size, freed after the file); a damaged zstd stream still gives the
    messages of the part before the damage, then BagDamagedError.
    """
    if not file.name.endswith('.zstd'):
        inner = _plain_records(file, str(file), on_topic)
        try:
            for i, rec in enumerate(inner):
                yield str(file), i, rec
        finally:
            inner.close()
        return
    with tempfile.TemporaryDirectory(prefix='terrain_som_bag_') as tmp:
        real = Path(tmp) / file.name[: -len('.zstd')]
        broken = _decompress_file(file, real)
        label = f'{file} (decompressed)'
        n = 0
        inner = _plain_records(real, label, on_topic)
        try:
            for rec in inner:
                yield label, n, rec
                n += 1
        except BagError as exc:  # what the partial file gives is the stream's fault
            if broken is None:
                raise
            raise BagDamagedError(
                f'{file}: damaged zstd stream ({broken}); {n} messages '
                f'read before the damage ({exc})'
            ) from None
        finally:
            inner.close()
        if broken is not None:
            raise BagDamagedError(
                f'{file}: damaged zstd stream ({broken}); {n} messages read before the damage'
            )


def decompress_message(data: bytes, label: str, index: int, topic: str) -> bytes:
    try:
        return zstd_module().decompress(data)
    except Exception as exc:  # noqa: BLE001 - zstd raises several kinds
        raise BagDamagedError(
            f'{label}: message index {index} on {topic!r} is not a valid '
            f'zstd frame although the bag is MESSAGE-compressed '
            f'({exc})'
        ) from None
