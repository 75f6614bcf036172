"""MCAP files read and written without copying messages through Python (replay's fast path).

rosbags reads every message of an MCAP file through ``BytesIO`` (three copies of each) and
writes them through two more; for a 30 Hz 640 x 480 bag that is most of a replay's time.
Replay needs few of the messages (clouds, poses) and copies the rest unchanged, so here:

- :class:`IndexedMcap` opens an MCAP file *with a summary section* (what ``ros2 bag record``
  and rosbags write; a file without one -- truncated, unfinished -- is refused with
  :class:`NotIndexedError` and read by :mod:`tunnel_bringup.bag_io`'s salvage instead). It memory-maps
  the file: a message of an uncompressed chunk is a ``memoryview`` of the map (no copy); a
  compressed chunk is decompressed once. The chunk CRC is checked when the file has one.
- :class:`SplicedMcapWriter` writes an MCAP file whose schemas and channels are written first
  (outside chunks), whose copied chunks are the input's chunk and message-index records byte for
  byte (``os.copy_file_range``: the kernel copies; a chunk holding schema or channel records is
  rewritten without them, since a renamed channel must not be redefined), and whose own
  messages go into new uncompressed chunks. :meth:`SplicedMcapWriter.close` writes the summary
  (schemas, channels, chunk indexes, statistics, summary offsets) and the footer, in the layout
  rosbags' writer uses. Chunks may overlap in time: indexed readers (rosbags, rosbag2's MCAP
  plugin, Foxglove) merge them in log-time order.

Record layouts are those of the MCAP specification (https://mcap.dev/spec): little-endian,
``opcode u8, length u64, content``; strings and byte arrays are ``u32 length`` prefixed.
"""

from __future__ import annotations

import contextlib
import errno
import heapq
import mmap
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x07, 0x08, 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F
#: Own messages are collected into chunks of about this many bytes.
CHUNK_BYTES = 4 << 20

_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_RECORD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class NotIndexedError(ValueError):
    """The file is not an MCAP file with a readable summary section."""


class DamagedChunkError(ValueError):
    """A chunk's records do not match its CRC or cannot be decompressed."""


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class Chunk:
    """A ChunkIndex record: where a chunk and its message indexes are in the file."""

    start_ns: int
    end_ns: int
    offset: int  # of the chunk record
    length: int  # of the chunk record
    index_offsets: dict[int, int]  # channel id -> offset of its MessageIndex record
    index_length: int  # of all its MessageIndex records (they follow the chunk record)
    compression: str
    compressed_size: int
    uncompressed_size: int


# --- decoding ---------------------------------------------------------------------------------

class _Cursor:
    """Reads MCAP primitives from a buffer."""

    def __init__(self, buf: Any, pos: int = 0, end: int | None = None):
        self.buf, self.pos = buf, pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> int:
        """Advance over ``n`` bytes; where they start."""
        p = self.pos
        if p + n > self.end:
            raise NotIndexedError(f"a record ends past its bounds (offset {p})")
        self.pos = p + n
        return p

    def u16(self) -> int:
        return _U16.unpack_from(self.buf, self.take(2))[0]

    def u32(self) -> int:
        return _U32.unpack_from(self.buf, self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack_from(self.buf, self.take(8))[0]

    def raw(self, n: int) -> bytes:
        p = self.take(n)
        return bytes(self.buf[p:p + n])

    def string(self) -> str:
        try:
            return self.raw(self.u32()).decode()
        except UnicodeDecodeError:
            raise NotIndexedError(f"a string that is not UTF-8 before offset {self.pos}") from None

    def string_map(self) -> dict[str, str]:
        end = self.pos + self.u32()
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


def _records(buf: Any, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, content start, content end) of the records in buf[start:end]."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise NotIndexedError(f"a record header is cut at offset {pos}")
        op, n = _RECORD.unpack_from(buf, pos)
        stop = pos + 9 + n
        if stop > end:
            raise NotIndexedError(f"record 0x{op:02x} at offset {pos} runs past its section")
        yield op, pos + 9, stop
        pos = stop


def _schema(c: _Cursor) -> Schema:
    return Schema(c.u16(), c.string(), c.string(), c.raw(c.u32()))


def _channel(c: _Cursor) -> Channel:
    return Channel(c.u16(), c.u16(), c.string(), c.string(), c.string_map())


def _chunk_index(c: _Cursor) -> Chunk:
    start, end, offset, length = c.u64(), c.u64(), c.u64(), c.u64()
    offsets_end = c.pos + c.u32()
    offsets = {}
    while c.pos < offsets_end:
        cid = c.u16()
        offsets[cid] = c.u64()
    index_length = c.u64()
    return Chunk(start, end, offset, length, offsets, index_length, c.string(), c.u64(), c.u64())


# --- reading ----------------------------------------------------------------------------------

class IndexedMcap:
    """An MCAP file with a summary section, memory-mapped (module docstring)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._file = self.path.open("rb")
        try:
            size = os.fstat(self._file.fileno()).st_size
            if size < 2 * len(MAGIC) + 9 + 20:
                raise NotIndexedError(f"{self.path.name}: too short for an MCAP file")
            self._map = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
            self._parse(size)
        except BaseException:
            self.close()
            raise

    def _parse(self, size: int) -> None:
        m = self._map
        if m[:len(MAGIC)] != MAGIC or m[size - len(MAGIC):] != MAGIC:
            raise NotIndexedError(f"{self.path.name}: no MCAP magic at both ends (truncated or unfinished)")
        footer = size - len(MAGIC) - 9 - 20
        op, n = _RECORD.unpack_from(m, footer)
        if op != OP_FOOTER or n != 20:
            raise NotIndexedError(f"{self.path.name}: no MCAP footer")
        summary_start = _U64.unpack_from(m, footer + 9)[0]
        if summary_start == 0 or summary_start >= footer:
            raise NotIndexedError(f"{self.path.name}: no summary section")
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        chunks: list[Chunk] = []
        self.message_count: int | None = None
        self.channel_counts: dict[int, int] = {}  # from the statistics record
        self.start_ns = self.end_ns = 0
        for op, a, b in _records(m, summary_start, footer):
            c = _Cursor(m, a, b)
            if op == OP_SCHEMA:
                s = _schema(c)
                self.schemas[s.id] = s
            elif op == OP_CHANNEL:
                ch = _channel(c)
                self.channels[ch.id] = ch
            elif op == OP_CHUNK_INDEX:
                chunks.append(_chunk_index(c))
            elif op == OP_STATISTICS:
                self.message_count = c.u64()
                c.u16(), c.u32(), c.u32(), c.u32(), c.u32()
                self.start_ns, self.end_ns = c.u64(), c.u64()
                counts_end = c.pos + c.u32()
                while c.pos < counts_end:
                    cid = c.u16()
                    self.channel_counts[cid] = c.u64()
        for ch in chunks:
            if ch.offset + ch.length + ch.index_length > summary_start or any(
                    not len(MAGIC) <= at <= summary_start - 15 for at in ch.index_offsets.values()):
                raise NotIndexedError(f"{self.path.name}: a chunk index points past the data section")
        self.chunks = sorted(chunks, key=lambda x: (x.start_ns, x.offset))
        self.data_end = summary_start

    # chunks --------------------------------------------------------------------------------

    def records(self, chunk: Chunk) -> Any:
        """The chunk's records (uncompressed): a view of the map, or decompressed bytes. Raises
        DamagedChunkError when they do not match the chunk's CRC or cannot be decompressed."""
        c = _Cursor(self._map, chunk.offset + 9, chunk.offset + chunk.length)
        c.u64(), c.u64()
        size, crc = c.u64(), c.u32()
        compression = c.string()
        n = c.u64()
        start = c.take(n)
        data = memoryview(self._map)[start:start + n]
        if compression:
            from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

            if compression not in DECOMPRESSORS:
                raise DamagedChunkError(f"chunk at offset {chunk.offset}: unsupported compression '{compression}'")
            try:
                data = memoryview(DECOMPRESSORS[compression](data, size))
            except Exception as exc:  # zstd and lz4 raise their own error types on damaged frames
                raise DamagedChunkError(f"chunk at offset {chunk.offset} does not decompress ({exc})") from None
        if len(data) != size:
            raise DamagedChunkError(f"chunk at offset {chunk.offset}: {len(data)} bytes, its header says {size}")
        if crc:
            from binascii import crc32

            if crc32(data) != crc:
                raise DamagedChunkError(f"chunk at offset {chunk.offset} fails its CRC check")
        return data

    def _index_entries(self, chunk: Chunk, cid: int) -> tuple[int, int]:
        """(offset, count) of the (log time, offset) pairs of channel ``cid``'s message index."""
        at = chunk.index_offsets[cid]
        op, n = _RECORD.unpack_from(self._map, at)
        if op != OP_MESSAGE_INDEX:
            raise DamagedChunkError(f"chunk at offset {chunk.offset}: no message index at offset {at}")
        c = _Cursor(self._map, at + 9, at + 9 + n)
        if c.u16() != cid:
            raise DamagedChunkError(f"chunk at offset {chunk.offset}: its index at {at} is of another channel")
        pairs = c.u32() // 16
        return c.take(pairs * 16), pairs

    def message_index(self, chunk: Chunk, channel_ids: Iterable[int]) -> list[tuple[int, int, int]]:
        """(log time, offset in the chunk's records, channel id) of the chunk's messages of
        ``channel_ids``, in log-time order."""
        out: list[tuple[int, int, int]] = []
        for cid in channel_ids:
            if cid in chunk.index_offsets:
                p, pairs = self._index_entries(chunk, cid)
                out += [(t, off, cid) for t, off in struct.iter_unpack("<QQ", self._map[p:p + pairs * 16])]
        out.sort()
        return out

    def messages(self, channel_ids: Iterable[int], on_chunk: Callable[[Chunk, Any], None] | None = None
                 ) -> Iterator[tuple[int, int, memoryview]]:
        """(channel id, log time, data) of the messages of ``channel_ids`` in log-time order
        (chunks that overlap in time merged). ``on_chunk(chunk, records)`` is called for every
        chunk, in order of its first message, before any of its messages is yielded; without it,
        a chunk holding none of ``channel_ids`` is not opened."""
        wanted = sorted(set(channel_ids))

        def one(chunk: Chunk) -> Iterator[tuple[int, int, int, Any]]:
            yield chunk.start_ns, -1, 0, None  # opened only when the merge reaches it
            if on_chunk is None and not any(cid in chunk.index_offsets for cid in wanted):
                return  # nothing to read in it and nobody to hand it to: not even decompressed
            recs = self.records(chunk)
            if on_chunk is not None:
                on_chunk(chunk, recs)
            for t, off, cid in self.message_index(chunk, wanted):
                if off + 9 + _MESSAGE_HEAD.size > len(recs):
                    raise DamagedChunkError(f"chunk at offset {chunk.offset}: a message offset lies past its records")
                op, n = _RECORD.unpack_from(recs, off)
                if op != OP_MESSAGE or n < _MESSAGE_HEAD.size or off + 9 + n > len(recs):
                    raise DamagedChunkError(f"chunk at offset {chunk.offset}: no message at offset {off}")
                yield t, off, cid, recs[off + 9 + _MESSAGE_HEAD.size:off + 9 + n]

        for t, off, cid, data in heapq.merge(*(one(c) for c in self.chunks), key=lambda m: (m[0], m[1] >= 0)):
            if off >= 0:
                yield cid, t, data

    def has_definitions(self, records: Any) -> bool:
        """Whether a chunk's records hold schema or channel records."""
        return any(op in (OP_SCHEMA, OP_CHANNEL) for op, _, _ in _records(records, 0, len(records)))

    def indexes_follow(self, chunk: Chunk) -> bool:
        """Whether the chunk's message indexes lie right after it (what writers do), so that
        chunk and indexes are one byte range."""
        lo, hi = chunk.offset + chunk.length, chunk.offset + chunk.length + chunk.index_length
        return all(lo <= off < hi for off in chunk.index_offsets.values())

    def counts(self, chunk: Chunk) -> dict[int, int]:
        """Messages of the chunk per channel (from its message index records)."""
        return {cid: self._index_entries(chunk, cid)[1] for cid in chunk.index_offsets}

    def fileno(self) -> int:
        return self._file.fileno()

    def close(self) -> None:
        m = getattr(self, "_map", None)
        if m is not None:
            with contextlib.suppress(BufferError):  # views of it are still in use: it closes when they go
                m.close()
        self._file.close()

    def __enter__(self) -> IndexedMcap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- writing ----------------------------------------------------------------------------------

def _record(op: int, content: bytes | bytearray) -> bytes:
    return _RECORD.pack(op, len(content)) + bytes(content)


def _string(s: str) -> bytes:
    b = s.encode()
    return _U32.pack(len(b)) + b


def _string_map(d: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in d.items())
    return _U32.pack(len(body)) + body


def schema_record(s: Schema) -> bytes:
    return _record(OP_SCHEMA, _U16.pack(s.id) + _string(s.name) + _string(s.encoding) + _U32.pack(len(s.data))
                   + s.data)


def channel_record(ch: Channel) -> bytes:
    return _record(OP_CHANNEL, _U16.pack(ch.id) + _U16.pack(ch.schema_id) + _string(ch.topic)
                   + _string(ch.message_encoding) + _string_map(ch.metadata))


def _chunk_index_record(ch: Chunk) -> bytes:
    offsets = b"".join(_U16.pack(cid) + _U64.pack(off) for cid, off in ch.index_offsets.items())
    return _record(OP_CHUNK_INDEX, struct.pack("<QQQQ", ch.start_ns, ch.end_ns, ch.offset, ch.length)
                   + _U32.pack(len(offsets)) + offsets + _U64.pack(ch.index_length) + _string(ch.compression)
                   + struct.pack("<QQ", ch.compressed_size, ch.uncompressed_size))


@dataclass
class _Pending:
    """Messages of the chunk being built: its records and, per channel, (log time, offset)."""

    records: bytearray = field(default_factory=bytearray)
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    start_ns: int = 2**63 - 1
    end_ns: int = 0


class SplicedMcapWriter:
    """An MCAP file made of copied chunks and new messages (module docstring)."""

    def __init__(self, path: str | Path, library: str = "tunnelnav", chunk_crc: bool = False):
        self.path = Path(path)
        self.chunk_crc = chunk_crc  # CRC of own chunks (rosbags writes none: 0 = not computed)
        self._f: BinaryIO = self.path.open("xb")
        self._f.write(MAGIC + _record(OP_HEADER, _string("ros2") + _string(library)))
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunks: list[Chunk] = []
        self.counts: dict[int, int] = {}
        self.start_ns, self.end_ns = 2**63 - 1, 0
        self._pending = _Pending()
        self.closed = False

    def add_schema(self, s: Schema) -> None:
        self.schemas[s.id] = s
        self._f.write(schema_record(s))

    def add_channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        self.counts.setdefault(ch.id, 0)
        self._f.write(channel_record(ch))

    def _span(self, start_ns: int, end_ns: int) -> None:
        self.start_ns, self.end_ns = min(self.start_ns, start_ns), max(self.end_ns, end_ns)

    # copied chunks -------------------------------------------------------------------------

    def copy_chunk(self, src: IndexedMcap, chunk: Chunk, records: Any) -> None:
        """Add one chunk of ``src`` (its ``records`` as :meth:`IndexedMcap.records` gave them)."""
        counts = src.counts(chunk)
        if src.has_definitions(records) or not src.indexes_follow(chunk):
            self._rewrite_without_definitions(src, chunk, records)
        else:
            self._f.flush()
            at = self._f.tell()
            _copy_range(src.fileno(), chunk.offset, self._f.fileno(), chunk.length + chunk.index_length)
            self._f.seek(0, os.SEEK_END)
            shift = at - chunk.offset
            self.chunks.append(Chunk(chunk.start_ns, chunk.end_ns, at, chunk.length,
                                     {cid: off + shift for cid, off in chunk.index_offsets.items()},
                                     chunk.index_length, chunk.compression, chunk.compressed_size,
                                     chunk.uncompressed_size))
        for cid, n in counts.items():
            self.counts[cid] = self.counts.get(cid, 0) + n
        if any(counts.values()):
            self._span(chunk.start_ns, chunk.end_ns)

    def _rewrite_without_definitions(self, src: IndexedMcap, chunk: Chunk, records: Any) -> None:
        pending = _Pending(start_ns=chunk.start_ns, end_ns=chunk.end_ns)
        for op, a, b in _records(records, 0, len(records)):
            if op in (OP_SCHEMA, OP_CHANNEL):
                continue
            if op == OP_MESSAGE:
                cid, _, t, _ = _MESSAGE_HEAD.unpack_from(records, a)
                pending.index.setdefault(cid, []).append((t, len(pending.records)))
            pending.records += records[a - 9:b]
        self._write_chunk(pending)

    # own messages --------------------------------------------------------------------------

    def write(self, channel_id: int, log_ns: int, data: bytes | memoryview) -> None:
        """One message of a channel added before."""
        p = self._pending
        p.index.setdefault(channel_id, []).append((log_ns, len(p.records)))
        p.records += _RECORD.pack(OP_MESSAGE, _MESSAGE_HEAD.size + len(data))
        p.records += _MESSAGE_HEAD.pack(channel_id, 0, log_ns, log_ns)
        p.records += data
        p.start_ns, p.end_ns = min(p.start_ns, log_ns), max(p.end_ns, log_ns)
        self.counts[channel_id] = self.counts.get(channel_id, 0) + 1
        self._span(log_ns, log_ns)
        if len(p.records) >= CHUNK_BYTES:
            self.flush_chunk()

    def flush_chunk(self) -> None:
        """Write the messages collected so far as a chunk."""
        if self._pending.records:
            self._write_chunk(self._pending)
            self._pending = _Pending()

    def _write_chunk(self, p: _Pending) -> None:
        f = self._f
        at = f.tell()
        n = len(p.records)
        crc = 0
        if self.chunk_crc:
            from binascii import crc32

            crc = crc32(p.records)
        head = struct.pack("<QQQI", p.start_ns, p.end_ns, n, crc) + _string("") + _U64.pack(n)
        f.write(_RECORD.pack(OP_CHUNK, len(head) + n) + head)
        f.write(p.records)
        length = f.tell() - at
        offsets = {}
        for cid, entries in p.index.items():
            offsets[cid] = f.tell()
            body = b"".join(struct.pack("<QQ", t, off) for t, off in entries)
            f.write(_record(OP_MESSAGE_INDEX, _U16.pack(cid) + _U32.pack(len(body)) + body))
        self.chunks.append(Chunk(p.start_ns, p.end_ns, at, length, offsets, f.tell() - at - length, "", n, n))

    # the end -------------------------------------------------------------------------------

    def close(self, metadata: dict[str, dict[str, str]] | None = None) -> None:
        """Write the last chunk, ``metadata`` records (name -> string map), the summary and the
        footer (idempotent)."""
        if self.closed:
            return
        self.flush_chunk()
        f = self._f
        meta_index = []
        for name, values in (metadata or {}).items():
            at = f.tell()
            f.write(_record(OP_METADATA, _string(name) + _string_map(values)))
            meta_index.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", at, f.tell() - at) + _string(name)))
        f.write(_record(OP_DATA_END, _U32.pack(0)))
        summary_start = f.tell()
        groups: list[tuple[int, int, int]] = []

        def group(op: int, records: list[bytes]) -> None:
            if records:
                at = f.tell()
                for r in records:
                    f.write(r)
                groups.append((op, at, f.tell() - at))

        group(OP_SCHEMA, [schema_record(s) for s in self.schemas.values()])
        group(OP_CHANNEL, [channel_record(c) for c in self.channels.values()])
        group(OP_CHUNK_INDEX, [_chunk_index_record(c) for c in self.chunks])
        group(OP_METADATA_INDEX, meta_index)
        counts = b"".join(_U16.pack(cid) + _U64.pack(n) for cid, n in sorted(self.counts.items()))
        start, end = (self.start_ns, self.end_ns) if self.end_ns else (0, 0)
        group(OP_STATISTICS, [_record(OP_STATISTICS, _U64.pack(sum(self.counts.values())) + _U16.pack(len(self.schemas))
                                      + struct.pack("<IIII", len(self.channels), 0, len(meta_index), len(self.chunks))
                                      + struct.pack("<QQ", start, end) + _U32.pack(len(counts)) + counts)])
        offset_start = f.tell()
        for op, at, n in groups:
            f.write(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, n)))
        f.write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, offset_start, 0)) + MAGIC)
        f.close()
        self.closed = True

    def abort(self) -> None:
        """Close the file as it is (no summary: readers salvage its complete chunks)."""
        if not self.closed:
            self.flush_chunk()
            self._f.close()
            self.closed = True


def _copy_range(src_fd: int, offset: int, dst_fd: int, length: int) -> None:
    """``length`` bytes of src from ``offset`` appended to dst by the kernel (copy_file_range;
    read/write where it is missing or refused, e.g. across file systems on old kernels)."""
    done = 0
    try:
        while done < length:
            n = os.copy_file_range(src_fd, dst_fd, length - done, offset + done)
            if n == 0:
                raise OSError("copy_file_range copied nothing (the source is shorter than its index says)")
            done += n
        return
    except (AttributeError, OSError) as exc:
        if done or getattr(exc, "errno", None) not in (None, errno.EXDEV, errno.EINVAL, errno.ENOSYS,
                                                       errno.EOPNOTSUPP, errno.EPERM):
            raise
    while done < length:
        block = os.pread(src_fd, min(length - done, 16 << 20), offset + done)
        if not block:
            raise OSError("the source is shorter than its index says")
        os.write(dst_fd, block)
        done += len(block)
