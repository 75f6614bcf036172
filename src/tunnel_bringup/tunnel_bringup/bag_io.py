"""ROS 2 bags for TunnelNav (rosbags, Jazzy format): crash-safe writing and tolerant reading.

Writing -- :class:`SegmentedBagWriter`. rosbags' writers are not crash safe: the MCAP writer keeps
up to 1 MiB of messages in memory and writes the file's index, footer and ``metadata.yaml`` only
in ``close()``; a killed process leaves a file that rosbags refuses ("File end magic is
invalid") and no ``metadata.yaml``. The sqlite3 writer commits only in ``close()``; a killed
process leaves nothing readable. So a recording is split into *closed segments*: every
``segment_s`` seconds the open segment is closed by rosbags (a complete, indexed file) and
moved into the bag folder, then ``metadata.yaml`` is rewritten atomically (temporary file +
rename) to list every closed segment. The bag folder is therefore a valid rosbag2 bag (split
files, as ``ros2 bag record --max-bag-duration`` writes them) at every instant; a SIGKILL loses
only the open segment (at most ``segment_s`` of data), which stays behind in ``.partial/``.

Reading -- :class:`BagSource` opens a bag folder (``metadata.yaml``), a single ``.mcap`` or a
``.db3`` with rosbags. When rosbags cannot open it (a truncated or unfinished file: no MCAP
footer, a malformed sqlite database, no ``metadata.yaml``) it salvages each file by scanning it
from the start and yields every complete message before the damage; :attr:`BagSource.error`
then names the problem in one line. An error while iterating stops the iteration the same way.
"""

from __future__ import annotations

import heapq
import os
import queue
import shutil
import sqlite3
import struct
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from tunnel_common.errors import InputError

#: The run's parameter file copied into a bag folder (replay reads the camera transforms from it).
PARAMS_FILE = "tunnelnav_params.yaml"
#: Where a recording keeps its open segment; left behind only by a killed recorder.
PARTIAL_DIR = ".partial"
BAG_VERSION = 9  # rosbag2 metadata version of Jazzy
STORAGES = ("mcap", "sqlite3")
STORAGE_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}


class BagError(InputError):
    """A bag that cannot be opened or written; the message is one line."""


# --- types and QoS --------------------------------------------------------------------------

@cache
def typestore() -> Any:
    """The rosbags type store of ROS 2 Jazzy (types found in the ament index are added to it)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def ensure_type(msgtype: str, msgdef: str = "") -> bool:
    """Make ``msgtype`` ('pkg/msg/Name') known to :func:`typestore`: from ``msgdef`` (the text a
    bag carries) or from ``share/<pkg>/msg/<Name>.msg`` of the ament index. False if unknown."""
    store = typestore()
    if msgtype in store.types:
        return True
    from rosbags.typesys import get_types_from_msg

    texts = [msgdef] if msgdef else []
    pkg, _, name = msgtype.partition("/msg/")
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            path = Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg"
            if path.is_file():
                texts.append(path.read_text())
        except (PackageNotFoundError, ValueError, OSError):
            pass
    except ImportError:
        pass
    for text in texts:
        try:
            store.register(get_types_from_msg(text, msgtype))
            store.generate_msgdef(msgtype, ros_version=2)
            return True
        except Exception:  # rosbags raises several types for an unusable definition
            store.types.pop(msgtype, None)
    return False


def make_qos(reliable: bool, transient_local: bool, depth: int) -> Any:
    """A rosbags Qos (what a bag stores as ``offered_qos_profiles``)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               deadline=never, lifespan=never, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=never, avoid_ros_namespace_conventions=False)


def qos_is_reliable(qos: Any) -> bool:
    from rosbags.interfaces import QosReliability

    return qos.reliability != QosReliability.BEST_EFFORT


def qos_is_latched(qos: Any) -> bool:
    from rosbags.interfaces import QosDurability

    return qos.durability == QosDurability.TRANSIENT_LOCAL


@dataclass(frozen=True)
class TopicSpec:
    """One topic of a bag: name, type, its definition and hash, the publishers' QoS."""

    name: str
    msgtype: str
    msgdef: str
    digest: str
    qos: tuple[Any, ...] = ()
    count: int = 0  # messages (when read from a bag; 0 if unknown)


def topic_spec(name: str, msgtype: str, qos: Iterable[Any] = (), msgdef: str = "", digest: str = "") -> TopicSpec:
    """A TopicSpec with the Jazzy definition and RIHS01 hash of ``msgtype``; raises BagError
    for a type that neither the type store, ``msgdef`` nor the ament index defines."""
    if not ensure_type(msgtype, msgdef):
        if msgdef and digest:
            return TopicSpec(name, msgtype, msgdef, digest, tuple(qos))
        raise BagError(f"topic {name}: message type {msgtype} is unknown (no definition in the bag or installed)")
    store = typestore()
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return TopicSpec(name, msgtype, text, store.hash_rihs01(msgtype), tuple(qos))


def add_connection(writer: Any, spec: TopicSpec) -> Any:
    """Register ``spec`` on an open rosbags Writer."""
    return writer.add_connection(spec.name, spec.msgtype, msgdef=spec.msgdef, rihs01=spec.digest,
                                 offered_qos_profiles=list(spec.qos))


def storage_plugin(storage: str) -> Any:
    from rosbags.rosbag2 import StoragePlugin

    if storage not in STORAGES:
        raise BagError(f"storage '{storage}' must be one of {', '.join(STORAGES)}")
    return StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3


class BackgroundWriter:
    """A rosbags Writer owned by a thread, so that the MCAP framing and the disk overlap the
    caller's work (replay: perception). ``open_writer()`` runs in that thread (sqlite3 handles
    must stay in the thread that made them) and returns ``(open writer, anything)``; the second
    item is :attr:`result`. An error of the thread is raised by the next :meth:`write` or by
    :meth:`close`, which always closes the bag."""

    def __init__(self, open_writer: Callable[[], tuple[Any, Any]], depth: int = 64):
        self._queue: queue.Queue[tuple[Any, int, bytes] | None] = queue.Queue(depth)
        self.error: BaseException | None = None
        self.result: Any = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(open_writer,), name="bag-writer", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self.error is not None:
            self._thread.join()
            raise self.error

    def write(self, connection: Any, timestamp_ns: int, data: bytes) -> None:
        if self.error is not None:
            raise self.error
        self._queue.put((connection, timestamp_ns, data))

    def _run(self, open_writer: Callable[[], tuple[Any, Any]]) -> None:
        try:
            writer, self.result = open_writer()
        except BaseException as exc:  # handed to the caller's thread
            self.error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            while (item := self._queue.get()) is not None:
                if self.error is None:
                    try:
                        writer.write(*item)
                    except BaseException as exc:
                        self.error = exc
        finally:
            try:
                writer.close()
            except BaseException as exc:
                self.error = self.error or exc

    def close(self) -> None:
        """Write what is queued, close the bag, re-raise a write error."""
        self._queue.put(None)
        self._thread.join()
        if self.error is not None:
            raise self.error


# --- writing: closed segments ---------------------------------------------------------------

@dataclass
class Segment:
    file: str
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def count(self) -> int:
        return sum(self.counts.values())


class SegmentedBagWriter:
    """A rosbag2 bag folder written as closed segments (module docstring).

    ``write`` takes serialized CDR bytes as they came off the wire. Timestamps are clamped to be
    non-decreasing so that the segments, read one after the other, are in time order.

    With ``append`` a folder that already holds a bag written by this class (same storage) is
    continued with new segments: a recorder restarted after a crash goes on with the same bag
    (the segment that was open at the crash is lost; its leftovers in ``.partial/`` are removed).
    Any other existing bag is refused."""

    def __init__(self, folder: str | Path, storage: str = "mcap", segment_s: float = 1.0, compress: bool = False,
                 clock: Any = time.monotonic, append: bool = False):
        self.folder = Path(folder)
        self.storage = storage
        self._plugin = storage_plugin(storage)
        if not segment_s > 0:
            raise BagError(f"segment_s = {segment_s} must be > 0")
        self.segment_s = float(segment_s)
        self.compress = compress and storage == "mcap"
        self._clock = clock
        self.topics: dict[str, TopicSpec] = {}
        self.segments: list[Segment] = []
        self._prior: dict[str, Any] | None = None  # what an appended bag held before
        self._last_ns = 0
        if self.folder.exists() and not self.folder.is_dir():
            raise BagError(f"{self.folder} exists and is not a folder")
        if (self.folder / "metadata.yaml").exists():
            if not append:
                raise BagError(f"{self.folder} already holds a bag (metadata.yaml); choose another output folder")
            self._resume()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            (self.folder / PARTIAL_DIR).mkdir(exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create the bag folder {self.folder}: {exc.strerror}") from None
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self._current: Segment | None = None
        self._opened_at = 0.0
        self.bytes_written = 0
        self.closed = False
        self._write_metadata()

    def _resume(self) -> None:
        """Continue a bag this class wrote (see the class docstring)."""
        import yaml
        from rosbags.rosbag2.metadata import parse_qos

        try:
            info = yaml.safe_load((self.folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            ours = (info.get("custom_data") or {}).get("writer") == WRITER_NAME
            stored = info["storage_identifier"]
        except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f"{self.folder} holds an unreadable metadata.yaml ({exc}); choose another folder") from None
        if not ours:
            raise BagError(f"{self.folder} already holds a bag not written by bag_recorder; choose another folder")
        if stored != self.storage:
            raise BagError(f"{self.folder} holds a {stored} bag: cannot append {self.storage} segments")
        for t in info.get("topics_with_message_count", []):
            meta = t["topic_metadata"]
            qos = tuple(parse_qos(meta.get("offered_qos_profiles", [])))
            try:
                spec = topic_spec(meta["name"], meta["type"], qos, digest=meta.get("type_description_hash", ""))
            except BagError:
                spec = TopicSpec(meta["name"], meta["type"], "", meta.get("type_description_hash", ""), qos)
            self.topics[spec.name] = spec
        self._prior = info
        self._last_ns = int(info["starting_time"]["nanoseconds_since_epoch"]) + int(info["duration"]["nanoseconds"])
        shutil.rmtree(self.folder / PARTIAL_DIR, ignore_errors=True)

    # public ---------------------------------------------------------------------------------

    def add_topic(self, spec: TopicSpec) -> None:
        """Declare a topic (listed in metadata.yaml from now on, even before its first message)."""
        known = self.topics.get(spec.name)
        if known is None or not known.msgdef:
            self.topics[spec.name] = spec

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message of a declared topic."""
        if self.closed:
            raise BagError("the bag is closed")
        if self._writer is not None and self._expired():
            self.close_segment()
        if self._writer is None:
            self._open_segment()
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = add_connection(self._writer, self.topics[topic])
        t = max(int(timestamp_ns), self._last_ns)
        self._last_ns = t
        self._writer.write(conn, t, data)
        seg = self._current
        assert seg is not None
        seg.counts[topic] = seg.counts.get(topic, 0) + 1
        seg.start_ns, seg.end_ns = min(seg.start_ns, t), max(seg.end_ns, t)
        self.bytes_written += len(data)

    def tick(self) -> None:
        """Close the open segment once it is ``segment_s`` old (call this periodically, so that a
        quiet topic does not keep data in an open segment)."""
        if self._writer is not None and self._expired():
            self.close_segment()

    @property
    def message_count(self) -> int:
        """Messages written by this writer (not those of an appended bag's earlier segments)."""
        return sum(s.count for s in self.segments) + (self._current.count if self._current else 0)

    def close_segment(self) -> None:
        """Close the open segment, move it into the bag and list it in metadata.yaml."""
        writer, seg = self._writer, self._current
        if writer is None or seg is None:
            return
        self._writer, self._current, self._conns = None, None, {}
        writer.close()
        staged = Path(writer.path)
        os.replace(staged / seg.file, self.folder / seg.file)
        shutil.rmtree(staged, ignore_errors=True)
        self.segments.append(seg)
        self._write_metadata()

    def close(self) -> None:
        """Close the last segment and finish the bag (idempotent)."""
        if self.closed:
            return
        self.close_segment()
        self._write_metadata()
        shutil.rmtree(self.folder / PARTIAL_DIR, ignore_errors=True)
        self.closed = True

    # internals ------------------------------------------------------------------------------

    def _expired(self) -> bool:
        return self._clock() - self._opened_at >= self.segment_s

    def _open_segment(self) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer

        index = len(self.segments) + (len(self._prior["relative_file_paths"]) if self._prior else 0)
        stem = f"{self.folder.name}_{index}"
        writer = Writer(self.folder / PARTIAL_DIR / stem, version=BAG_VERSION, storage_plugin=self._plugin)
        if self.compress:
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        self._writer = writer
        self._current = Segment(stem + STORAGE_SUFFIX[self.storage])
        self._opened_at = self._clock()

    def _write_metadata(self) -> None:
        write_metadata(self.folder, self.storage, self.topics.values(), self.segments,
                       compression="zstd" if self.compress else "", prior=self._prior)


#: ``custom_data.writer`` of the bags SegmentedBagWriter writes (and may append to).
WRITER_NAME = "tunnelnav SegmentedBagWriter"


def write_metadata(folder: Path, storage: str, topics: Iterable[TopicSpec], segments: list[Segment],
                   compression: str = "", prior: dict[str, Any] | None = None, writer: str = WRITER_NAME) -> None:
    """``metadata.yaml`` of a bag made of ``segments`` (after the files of ``prior``, the
    metadata of the bag appended to), in the layout rosbags' Writer.close writes; replaced
    atomically. ``writer`` goes into ``custom_data.writer``."""
    import yaml
    from rosbags.rosbag2.metadata import dump_qos_v9

    counts: dict[str, int] = {}
    starts, ends = [s.start_ns for s in segments if s.count], [s.end_ns for s in segments if s.count]
    files = [{"path": s.file, "starting_time": {"nanoseconds_since_epoch": s.start_ns if s.count else 0},
              "duration": {"nanoseconds": max(0, s.end_ns - s.start_ns) if s.count else 0},
              "message_count": s.count} for s in segments]
    paths = [s.file for s in segments]
    if prior is not None:
        for t in prior.get("topics_with_message_count", []):
            counts[t["topic_metadata"]["name"]] = int(t["message_count"])
        if prior.get("message_count"):
            starts.append(int(prior["starting_time"]["nanoseconds_since_epoch"]))
            ends.append(starts[-1] + int(prior["duration"]["nanoseconds"]))
        files = list(prior.get("files", [])) + files
        paths = list(prior.get("relative_file_paths", [])) + paths
    for s in segments:
        for t, n in s.counts.items():
            counts[t] = counts.get(t, 0) + n
    start, end = min(starts, default=0), max(ends, default=0)
    info = {
        "version": BAG_VERSION,
        "storage_identifier": storage,
        "relative_file_paths": paths,
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(counts.values()),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": dump_qos_v9(list(t.qos)),
                                "type_description_hash": t.digest},
             "message_count": counts.get(t.name, 0)} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": files,
        "custom_data": {"writer": writer, "storage_compression": compression or "none"},
        "ros_distro": "jazzy",
    }
    tmp = folder / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    os.replace(tmp, folder / "metadata.yaml")


# --- reading --------------------------------------------------------------------------------

#: What rosbags and its storage back ends raise on damaged input.
def _read_errors() -> tuple[type[BaseException], ...]:
    import apsw
    from rosbags.rosbag2 import ReaderError

    return (ReaderError, apsw.Error, sqlite3.Error, OSError, ValueError, KeyError, TypeError, IndexError,
            struct.error, EOFError, AssertionError)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class _SalvageMcapReader:
    """A scan of an MCAP file from its start that needs no footer or index (a truncated or
    unfinished file); built on rosbags' own record scanners."""

    def __init__(self, path: Path):
        from rosbags.rosbag2.storage_mcap import McapReader

        self.reader = McapReader(path)
        self.error: str | None = None

    def open(self) -> None:
        from rosbags.rosbag2 import ReaderError
        from rosbags.rosbag2.storage_mcap import read_sized, read_string

        r = self.reader
        r.bio = r.path.open("rb")
        size = r.path.stat().st_size
        if r.bio.read(8) != b"\x89MCAP0\r\n":
            raise ReaderError("not an MCAP file (bad magic)")
        if r.bio.read(1) != b"\x01":
            raise ReaderError("MCAP header record missing")
        from io import BytesIO

        if read_string(BytesIO(read_sized(r.bio))) != "ros2":
            raise ReaderError("MCAP profile is not ros2")
        r.data_start = r.bio.tell()
        r.data_end = size
        try:
            r.meta_scan()  # schemas and channels (stops at the damage)
        except _read_errors() as exc:
            self.error = _one_line(exc)

    @property
    def connections(self) -> list[Any]:
        return self.reader.connections

    def messages(self) -> Iterator[tuple[Any, int, bytes]]:
        yield from self.reader.messages_scan(self.reader.connections)

    def close(self) -> None:
        if self.reader.bio is not None:
            self.reader.bio.close()
            self.reader.bio = None


def _truncated_sqlite_copy(path: Path) -> Path | None:
    """A temporary copy of a truncated sqlite file whose header claims only the pages present
    (sqlite refuses a file shorter than its header's page count), or None if it is not short."""
    import tempfile

    with path.open("rb") as f:
        header = f.read(100)
    if len(header) < 100 or not header.startswith(b"SQLite format 3\0"):
        return None
    page = struct.unpack(">H", header[16:18])[0]
    page = 65536 if page == 1 else page
    claimed = struct.unpack(">I", header[28:32])[0]
    present = path.stat().st_size // page
    if not 0 < present < claimed:
        return None
    fd, name = tempfile.mkstemp(suffix=".db3", prefix="tunnelnav_salvage_")
    with os.fdopen(fd, "wb") as out, path.open("rb") as src:
        shutil.copyfileobj(src, out)
        out.truncate(present * page)
        out.seek(28)
        out.write(struct.pack(">I", present))
    return Path(name)


class _SalvageSqliteReader:
    """Rows of a damaged rosbag2 sqlite3 file in insertion order, up to the first bad page (a
    truncated file is read from a copy whose header claims only the pages present)."""

    def __init__(self, path: Path):
        self.path = path
        self.db: sqlite3.Connection | None = None
        self.connections: list[Any] = []
        self.error: str | None = None
        self._copy: Path | None = None

    def open(self) -> None:
        from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
        from rosbags.rosbag2.metadata import parse_qos

        self._copy = _truncated_sqlite_copy(self.path)
        self.db = sqlite3.connect(f"file:{self._copy or self.path}?mode=ro&immutable=1", uri=True)
        cols = [r[1] for r in self.db.execute("PRAGMA table_info(topics)")]
        has_hash = "type_description_hash" in cols
        rows = self.db.execute("SELECT id, name, type, serialization_format, offered_qos_profiles"
                               + (", type_description_hash" if has_hash else "") + " FROM topics").fetchall()
        defs: dict[str, tuple[str, str]] = {}
        try:
            for t, enc, text in self.db.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"):
                defs[t] = (enc, text)
        except sqlite3.Error:
            pass
        for row in rows:
            cid, name, msgtype, fmt, qos = row[:5]
            enc, text = defs.get(msgtype, ("", ""))
            msgdef = MessageDefinition(MessageDefinitionFormat.MSG if enc == "ros2msg" else
                                       MessageDefinitionFormat.IDL if enc == "ros2idl" else
                                       MessageDefinitionFormat.NONE, text)
            try:
                qos_list = parse_qos(qos) if qos else []
            except Exception:  # damaged QoS text: keep the topic without it
                qos_list = []
            self.connections.append(Connection(cid, name, msgtype, msgdef, row[5] if has_hash else "", 0,
                                               ConnectionExtRosbag2(fmt, qos_list), self))

    def messages(self) -> Iterator[tuple[Any, int, bytes]]:
        assert self.db is not None
        conns = {c.id: c for c in self.connections}
        for cid, t, data in self.db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
            if cid in conns:
                yield conns[cid], int(t), bytes(data)

    def close(self) -> None:
        if self.db is not None:
            self.db.close()
            self.db = None
        if self._copy is not None:
            self._copy.unlink(missing_ok=True)
            self._copy = None


class _StorageFile:
    """A storage file that rosbags opens normally (indexed MCAP, sound sqlite3)."""

    def __init__(self, reader: Any):
        self.reader = reader
        self.connections = list(reader.connections)
        self.error: str | None = None

    def messages(self) -> Iterator[tuple[Any, int, bytes]]:
        yield from self.reader.messages(self.connections)

    def close(self) -> None:
        self.reader.close()


def _open_file(path: Path) -> tuple[Any, str | None]:
    """A reader of one storage file and the problem found (None when it opened normally)."""
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    errors = _read_errors()
    normal = McapReader(path) if path.suffix == ".mcap" else Sqlite3Reader(path)
    try:
        normal.open()
        return _StorageFile(normal), None
    except errors as exc:
        problem = _explain(_one_line(exc))
    salvage = _SalvageMcapReader(path) if path.suffix == ".mcap" else _SalvageSqliteReader(path)
    try:
        salvage.open()
    except errors as exc:
        salvage.close()
        return None, f"{problem}; nothing salvageable ({_one_line(exc)})"
    return salvage, problem


def _explain(problem: str) -> str:
    """The reason rosbags gave, in words a user can act on."""
    if "end magic" in problem or "footer" in problem:
        return "truncated or unfinished MCAP file (no footer), read by scanning"
    if "malformed" in problem:
        return "damaged or truncated sqlite3 database, read row by row"
    return f"{problem}, read by scanning"


class BagSource:
    """Every message of a bag in time order, as ``(TopicSpec, timestamp_ns, raw CDR bytes)``.

    ``path`` is a bag folder with ``metadata.yaml``, a single ``.mcap`` / ``.db3`` file, or a
    folder holding such files without ``metadata.yaml`` (an unfinished recording). Damage is
    reported in :attr:`error` (one line) and never raised by :meth:`messages`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (a folder with metadata.yaml, a .mcap or a .db3)")
        self.error: str | None = None
        self.salvaged = False
        self.storage = ""
        self.topics: dict[str, TopicSpec] = {}
        self.message_count: int | None = None
        self._reader: Any = None
        self._salvage: list[Any] = []
        self._specs: dict[tuple[str, str], TopicSpec] = {}
        self._open()

    # properties -----------------------------------------------------------------------------

    @property
    def folder(self) -> Path:
        return self.path if self.path.is_dir() else self.path.parent

    @property
    def params_file(self) -> Path | None:
        """The run's parameter file recorded beside the bag, if any."""
        p = self.folder / PARAMS_FILE
        return p if p.is_file() else None

    @property
    def interrupted(self) -> bool:
        """A recorder was killed while writing this bag (its open segment was lost)."""
        d = self.folder / PARTIAL_DIR
        return d.is_dir() and any(d.iterdir())

    def topics_of_type(self, msgtype: str) -> list[str]:
        return [t.name for t in self.topics.values() if t.msgtype == msgtype]

    @property
    def storage_files(self) -> list[Path]:
        """The bag's storage files (those metadata.yaml lists, else those present)."""
        return self._files()

    @property
    def sound(self) -> bool:
        """rosbags opened the bag normally (nothing salvaged, no damage found so far)."""
        return self._reader is not None and self.error is None

    # opening --------------------------------------------------------------------------------

    def _open(self) -> None:
        from rosbags.rosbag2 import Reader

        try:
            reader = Reader(self.path)
            reader.open()
        except FileNotFoundError as exc:
            if not self.path.is_dir():
                raise BagError(f"{self.path}: {exc}") from None
            self._open_salvage(f"no metadata.yaml ({exc})")
            return
        except _read_errors() as exc:
            self._open_salvage(_one_line(exc))
            return
        self._reader = reader
        self.storage = _storage_of(self.path, reader)
        self.message_count = int(reader.message_count)
        self._add_connections(reader.connections)

    def _files(self) -> list[Path]:
        if self.path.is_file():
            return [self.path]
        meta = self.path / "metadata.yaml"
        if meta.is_file():
            try:
                import yaml

                info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                files = [self.path / Path(x).name for x in info["relative_file_paths"]]
                return [f for f in files if f.is_file()]
            except Exception:  # a damaged metadata.yaml: fall back to the files present
                pass
        return sorted(p for p in self.path.iterdir() if p.suffix in (".mcap", ".db3") and p.is_file())

    def _open_salvage(self, why: str) -> None:
        files = self._files()
        if not files:
            raise BagError(f"{self.path}: not a readable bag ({why}) and no .mcap/.db3 file to salvage")
        self.salvaged = True
        problems = []
        for f in files:
            reader, problem = _open_file(f)
            if problem:
                problems.append(f"{f.name}: {problem}" if self.path.is_dir() else problem)
            if reader is not None:
                self._salvage.append(reader)
                self._add_connections(reader.connections)
                self.storage = "mcap" if f.suffix == ".mcap" else "sqlite3"
        self.error = "; ".join(problems) or why
        if not self._salvage:
            raise BagError(f"{self.path}: not readable: {self.error}")

    def _add_connections(self, connections: Iterable[Any]) -> None:
        for c in connections:
            key = (c.topic, c.msgtype)
            if key in self._specs:
                continue
            spec = TopicSpec(c.topic, c.msgtype, c.msgdef.data, c.digest or "",
                             tuple(getattr(c.ext, "offered_qos_profiles", ()) or ()), int(c.msgcount or 0))
            self._specs[key] = spec
            self.topics.setdefault(c.topic, spec)

    # reading --------------------------------------------------------------------------------

    def messages(self) -> Iterator[tuple[TopicSpec, int, bytes]]:
        """Messages in time order; stops at the first damaged record (see :attr:`error`)."""
        if self._reader is not None:
            sources: list[Iterator[tuple[Any, int, bytes]]] = [self._reader.messages()]
        else:
            sources = [r.messages() for r in self._salvage]
        streams = [self._guarded(s) for s in sources]
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams, key=lambda m: m[1])
        for conn, t, data in merged:
            yield self._specs[(conn.topic, conn.msgtype)], t, data

    def _guarded(self, it: Iterator[tuple[Any, int, bytes]]) -> Iterator[tuple[Any, int, bytes]]:
        errors = _read_errors()
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except errors as exc:
                where = f"stopped at a damaged record ({_one_line(exc)})"
                self.error = f"{self.error}; {where}" if self.error else where
                return
            yield item

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except _read_errors():
                pass
            self._reader = None
        for r in self._salvage:
            r.close()
        self._salvage = []

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _storage_of(path: Path, reader: Any) -> str:
    if path.suffix == ".db3":
        return "sqlite3"
    if path.suffix == ".mcap":
        return "mcap"
    try:
        import yaml

        return str(yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
                   ["storage_identifier"])
    except Exception:  # only informative
        return "mcap"
