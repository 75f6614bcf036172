"""Replay's fast path: indexed MCAP in, MCAP out, the input copied chunk by chunk.

:func:`tunnel_bringup.replay.replay_bag` takes this path when every storage file of the input
opens as an :class:`~tunnel_bringup.mcap_splice.IndexedMcap` whose channel and schema ids agree
across files, the output is MCAP and the inputs are copied (the default). Then

- only the messages the nodes use (the cameras' clouds, ``/vehicle/pose``, ``/vehicle/velocity``)
  are read, as views of the memory-mapped input (uncompressed chunks) -- the clouds are never
  copied before perception reads them;
- every input chunk is copied into the output by the kernel, byte for byte, when the replay
  reaches it (a chunk carrying the input's schema or channel records is rewritten without them:
  the output defines every channel once, with the input's ids, and renames the recorded copies
  of the replay's own topics to ``/recorded/<topic>``);
- the replay's messages go into new chunks of the same file.

The output is the same bag as the rosbags path writes (same topics, messages, QoS and
``metadata.yaml``), except for how its chunks are laid out. Damage found on the way (a chunk
that fails its CRC or does not decompress) stops the replay there, like the rosbags path: the
output holds everything before it and the error is named.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from tunnel_bringup.bag_io import BackgroundWriter, Segment, TopicSpec, topic_spec, write_metadata
from tunnel_bringup.mcap_splice import (
    Channel,
    DamagedChunkError,
    IndexedMcap,
    NotIndexedError,
    Schema,
    SplicedMcapWriter,
)

#: custom_data.writer of the bags this path writes.
WRITER_NAME = "tunnelnav replay"


def open_indexed(files: list[Path]) -> list[IndexedMcap] | None:
    """Every file as an IndexedMcap whose ids agree with the others', or None (then replay
    reads the bag with rosbags)."""
    if not files or any(f.suffix != ".mcap" for f in files):
        return None
    opened: list[IndexedMcap] = []
    try:
        for f in files:
            opened.append(IndexedMcap(f))
    except (NotIndexedError, OSError, ValueError):
        for m in opened:
            m.close()
        return None
    channels: dict[int, tuple[str, str]] = {}
    schemas: dict[int, Schema] = {}
    for m in opened:
        for s in m.schemas.values():
            if schemas.setdefault(s.id, s) != s:
                break
        else:
            for ch in m.channels.values():
                key = (ch.topic, m.schemas[ch.schema_id].name if ch.schema_id in m.schemas else "")
                if channels.setdefault(ch.id, key) != key:
                    break
            else:
                continue
        for x in opened:
            x.close()
        return None
    return opened


def _qos_text(qos: Any) -> str:
    """A channel's offered_qos_profiles as rosbags' Writer writes it (YAML of the v9 dump)."""
    from io import StringIO

    from rosbags.rosbag2.metadata import dump_qos_v9
    from ruamel.yaml import YAML

    stream = StringIO()
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    yaml.dump(dump_qos_v9([qos]), stream)
    return stream.getvalue().strip()


class _Output:
    """The output file: every input channel (renamed where the replay produces its topic) and
    the replay's channels."""

    def __init__(self, path: Path, mcaps: list[IndexedMcap], outputs: dict[str, tuple[str, Any]],
                 recorded_prefix: str, specs: dict[str, TopicSpec], copy_inputs: bool = True):
        self.writer = SplicedMcapWriter(path)
        schemas = {s.id: s for m in mcaps for s in m.schemas.values()} if copy_inputs else {}
        channels = {c.id: c for m in mcaps for c in m.channels.values()} if copy_inputs else {}
        for s in schemas.values():
            self.writer.add_schema(s)
        self.topics: dict[int, TopicSpec] = {}
        for ch in channels.values():
            name = recorded_prefix + ch.topic if ch.topic in outputs else ch.topic
            self.writer.add_channel(replace(ch, topic=name))
            spec = specs.get(ch.topic)
            if spec is not None:
                self.topics[ch.id] = replace(spec, name=name)
        self.ids: dict[str, int] = {}
        next_channel = max(channels, default=0) + 1
        next_schema = max(schemas, default=0) + 1
        for name, (msgtype, qos) in outputs.items():
            spec = topic_spec(name, msgtype, (qos,))
            data = spec.msgdef.encode()
            sid = next((s.id for s in self.writer.schemas.values() if s.name == msgtype and s.data == data), None)
            if sid is None:
                sid, next_schema = next_schema, next_schema + 1
                self.writer.add_schema(Schema(sid, msgtype, "ros2msg", data))
            self.writer.add_channel(Channel(next_channel, sid, name, "cdr", {"offered_qos_profiles": _qos_text(qos)}))
            self.ids[name] = next_channel
            self.topics[next_channel] = spec
            next_channel += 1

    def close(self, folder: Path) -> None:
        """The summary, then metadata.yaml (and its text in the file, as rosbags writes it)."""
        w = self.writer
        counts = {self.topics[cid].name: n for cid, n in w.counts.items() if cid in self.topics}
        seg = Segment(w.path.name, w.start_ns, w.end_ns, counts)
        if not seg.count:
            seg.start_ns, seg.end_ns = 2**63 - 1, 0
        write_metadata(folder, "mcap", self.topics.values(), [seg], writer=WRITER_NAME)
        text = (folder / "metadata.yaml").read_text()
        w.close({"rosbag2": {"serialized_metadata": text}})


class _Ops:
    """The output as :class:`~tunnel_bringup.bag_io.BackgroundWriter` drives it:
    ``write(channel id, t_ns, data)`` writes a message, ``write(IndexedMcap, chunk, records)``
    copies a chunk of that file, in the order they were asked for."""

    def __init__(self, out: _Output, folder: Path):
        self.out, self.folder = out, folder

    def write(self, what: int | IndexedMcap, a: Any, b: Any) -> None:
        if isinstance(what, IndexedMcap):
            self.out.writer.copy_chunk(what, a, b)
        else:
            self.out.writer.write(what, a, b)

    def close(self) -> None:
        self.out.close(self.folder)


def _needed(mcaps: list[IndexedMcap], needed: dict[str, str]) -> list[dict[int, tuple[str, str]]]:
    """Per file: channel id -> (topic, type) of the channels the nodes read."""
    out = []
    for m in mcaps:
        ids = {}
        for ch in m.channels.values():
            msgtype = m.schemas[ch.schema_id].name if ch.schema_id in m.schemas else ""
            if needed.get(ch.topic) == msgtype:
                ids[ch.id] = (ch.topic, msgtype)
        out.append(ids)
    return out


def spliced_replay(mcaps: list[IndexedMcap], out_path: Path, needed: dict[str, str],
                   feed: Callable[[str, str, int, Any], list[Any]], finish: Callable[[], list[Any]],
                   outputs: dict[str, tuple[str, Any]], recorded_prefix: str, specs: dict[str, TopicSpec],
                   on_message: Callable[[], None], copy_inputs: bool = True
                   ) -> tuple[int, int | None, int | None, str | None, bool]:
    """Run ``feed(topic, type, t_ns, data)`` (the replay engine) on the ``needed`` messages (topic
    -> type) of ``mcaps`` in time order and write the output bag into ``out_path`` (a folder
    that does not exist); ``copy_inputs`` False leaves the input out of it. Returns (input
    messages copied (not copying: read), first and last input time, the damage found or None,
    interrupted)."""
    out_path.mkdir(parents=True)
    ops: list[_Ops] = []

    def open_output() -> tuple[_Ops, None]:
        ops.append(_Ops(_Output(out_path / f"{out_path.name}.mcap", mcaps, outputs, recorded_prefix, specs,
                                copy_inputs), out_path))
        return ops[0], None

    # the writer thread copies chunks (copy_file_range releases the GIL) while perception runs
    background = BackgroundWriter(open_output)
    out = ops[0].out
    error: str | None = None
    interrupted = False

    def stream(m: IndexedMcap, ids: dict[int, tuple[str, str]]) -> Iterator[tuple[int, str, str, Any]]:
        copy = (lambda chunk, recs: background.write(m, chunk, recs)) if copy_inputs else None
        for cid, t, data in m.messages(ids, on_chunk=copy):
            topic, msgtype = ids[cid]
            yield t, topic, msgtype, data

    def write(items: list[Any]) -> None:
        for o in items:
            background.write(out.ids[o.topic], o.t_ns, o.data)

    streams = [stream(m, ids) for m, ids in zip(mcaps, _needed(mcaps, needed), strict=True)]
    first = last = None
    fed = 0
    try:
        for t, topic, msgtype, data in heapq.merge(*streams, key=lambda x: x[0]):
            first = t if first is None else first
            last = t
            fed += 1
            write(feed(topic, msgtype, t, data))
            on_message()
        write(finish())
        spans = [(m.start_ns, m.end_ns) for m in mcaps if m.message_count]
        if spans:  # the whole bag was read: its span, as the statistics give it
            first, last = min(a for a, _ in spans), max(b for _, b in spans)
    except (DamagedChunkError, NotIndexedError) as exc:
        error = str(exc)
        write(finish())
    except KeyboardInterrupt:
        interrupted = True
    finally:
        background.close()
    copied = sum(n for cid, n in out.writer.counts.items() if cid not in out.ids.values())
    return copied if copy_inputs else fed, first, last, error, interrupted
