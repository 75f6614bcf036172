"""MCAP read through a memory map and written by splicing chunks (tunnel_bringup.mcap_splice), and
replay's fast path built on it (tunnel_bringup.replay_splice): what rosbags reads back, time
order across overlapping chunks, renamed channels, damage, and the same output as the rosbags
path."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapReader

from tunnel_bringup import replay, replay_splice
from tunnel_bringup.bag_io import BagSource, typestore
from tunnel_bringup.mcap_splice import (
    Channel,
    DamagedChunkError,
    IndexedMcap,
    NotIndexedError,
    Schema,
    SplicedMcapWriter,
)
from tunnel_bringup.sample_bag import SAMPLE_NAME
from tunnelnav_testing import REPO

SAMPLE = REPO / "bags" / "samples" / SAMPLE_NAME


def rosbags_file(path: Path, messages: list[tuple[str, int, str]], chunk: int | None = None) -> Path:
    """An MCAP file written by rosbags: (topic, t_ns, text) std_msgs/String messages."""
    store = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, t, text in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, "std_msgs/msg/String", typestore=store)
            w.write(conns[topic], t, store.serialize_cdr(store.types["std_msgs/msg/String"](data=text),
                                                         "std_msgs/msg/String"))
    return path / f"{path.name}.mcap"


def read_all(path: Path) -> list[tuple[str, int, str]]:
    """(topic, t, text) of every message, as rosbags' indexed reader gives them."""
    store = typestore()
    r = McapReader(path)
    r.open()
    try:
        return [(c.topic, t, store.deserialize_cdr(raw, c.msgtype).data) for c, t, raw in r.messages(r.connections)]
    finally:
        r.close()


STRING_DEF = "string data\n"


def string_channels(w: SplicedMcapWriter, topics: dict[int, str]) -> None:
    w.add_schema(Schema(1, "std_msgs/msg/String", "ros2msg", STRING_DEF.encode()))
    for cid, topic in topics.items():
        w.add_channel(Channel(cid, 1, topic, "cdr", {"offered_qos_profiles": ""}))


def cdr(text: str) -> bytes:
    store = typestore()
    return bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))


def test_copied_chunks_and_new_messages_read_back_in_time_order(tmp_path):
    src = rosbags_file(tmp_path / "in", [("/a", 10 * k, f"a{k}") for k in range(50)]
                       + [("/b", 10 * k + 5, f"b{k}") for k in range(50)])
    with IndexedMcap(src) as m:
        assert m.message_count == 100 and (m.start_ns, m.end_ns) == (0, 495)
        assert {c.topic for c in m.channels.values()} == {"/a", "/b"}
        w = SplicedMcapWriter(tmp_path / "out.mcap")
        for s in m.schemas.values():
            w.add_schema(s)
        for c in m.channels.values():
            w.add_channel(c)
        w.add_channel(Channel(9, 1, "/new", "cdr", {}))
        a_id = next(c.id for c in m.channels.values() if c.topic == "/a")
        got = []
        for cid, t, data in m.messages([a_id], on_chunk=lambda chunk, recs: w.copy_chunk(m, chunk, recs)):
            assert bytes(data) == cdr(f"a{t // 10}")
            got.append((cid, t))
            w.write(9, t + 1, cdr(f"new{t}"))  # overlaps the copied chunk in time
        assert got == [(a_id, 10 * k) for k in range(50)]
        w.close()
    out = read_all(tmp_path / "out.mcap")
    assert [x[1] for x in out] == sorted(x[1] for x in out)  # merged in log-time order
    assert sorted(out) == sorted([("/a", 10 * k, f"a{k}") for k in range(50)]
                                 + [("/b", 10 * k + 5, f"b{k}") for k in range(50)]
                                 + [("/new", 10 * k + 1, f"new{10 * k}") for k in range(50)])
    with IndexedMcap(tmp_path / "out.mcap") as again:  # and it is indexed itself
        assert again.message_count == 150


def test_a_chunk_with_channel_records_is_rewritten_so_a_renamed_channel_stays_renamed(tmp_path):
    src = rosbags_file(tmp_path / "in", [("/perception/axis", k, f"x{k}") for k in range(5)])
    with IndexedMcap(src) as m:
        assert m.has_definitions(m.records(m.chunks[0]))  # rosbags writes them into the first chunk
        w = SplicedMcapWriter(tmp_path / "out.mcap")
        for s in m.schemas.values():
            w.add_schema(s)
        (ch,) = m.channels.values()
        w.add_channel(Channel(ch.id, ch.schema_id, "/recorded/perception/axis", ch.message_encoding, ch.metadata))
        for chunk in m.chunks:
            w.copy_chunk(m, chunk, m.records(chunk))
        w.close()
    assert read_all(tmp_path / "out.mcap") == [("/recorded/perception/axis", k, f"x{k}") for k in range(5)]


def test_compressed_chunks_are_copied_compressed(tmp_path):
    with IndexedMcap(SAMPLE / f"{SAMPLE_NAME}.mcap") as m:
        assert {c.compression for c in m.chunks} == {"zstd"}
        w = SplicedMcapWriter(tmp_path / "out.mcap")
        for s in m.schemas.values():
            w.add_schema(s)
        for c in m.channels.values():
            w.add_channel(c)
        for chunk in m.chunks:
            w.copy_chunk(m, chunk, m.records(chunk))
        w.close()
    with IndexedMcap(tmp_path / "out.mcap") as copy:
        assert "zstd" in {c.compression for c in copy.chunks}
    r1, r2 = McapReader(SAMPLE / f"{SAMPLE_NAME}.mcap"), McapReader(tmp_path / "out.mcap")
    r1.open(), r2.open()
    try:
        a = [(c.topic, t, bytes(raw)) for c, t, raw in r1.messages(r1.connections)]
        b = [(c.topic, t, bytes(raw)) for c, t, raw in r2.messages(r2.connections)]
    finally:
        r1.close(), r2.close()
    assert a == b and len(a) > 100


def test_a_chunk_that_fails_its_crc_is_named(tmp_path):
    path = tmp_path / "crc.mcap"
    w = SplicedMcapWriter(path, chunk_crc=True)
    string_channels(w, {1: "/a"})
    for k in range(3):
        w.write(1, k, cdr(f"hello{k}"))
        w.flush_chunk()
    w.close()
    with IndexedMcap(path) as m:
        assert [t for _, t, _ in m.messages([1])] == [0, 1, 2]
        at = m.chunks[1].offset
    data = bytearray(path.read_bytes())
    i = data.index(b"hello1", at)
    data[i] = ord("j")
    path.write_bytes(bytes(data))
    with IndexedMcap(path) as m:
        seen = []
        with pytest.raises(DamagedChunkError, match=f"chunk at offset {at} fails its CRC"):
            for _, t, _ in m.messages([1]):
                seen.append(t)
        assert seen == [0]


@pytest.mark.parametrize("cut", [0.5, 0.999])
def test_a_file_without_its_summary_is_not_indexed(tmp_path, cut):
    data = (SAMPLE / f"{SAMPLE_NAME}.mcap").read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(NotIndexedError):
        IndexedMcap(path)
    assert replay_splice.open_indexed([path]) is None


def test_files_whose_channel_ids_disagree_are_not_spliced(tmp_path):
    a = rosbags_file(tmp_path / "a", [("/x", 1, "x"), ("/y", 2, "y")])
    b = rosbags_file(tmp_path / "b", [("/y", 3, "y"), ("/x", 4, "x")])  # /x is channel 2 here
    assert replay_splice.open_indexed([a, b]) is None
    c = rosbags_file(tmp_path / "c", [("/x", 5, "x"), ("/y", 6, "y")])
    opened = replay_splice.open_indexed([a, c])
    assert opened is not None and len(opened) == 2
    for m in opened:
        m.close()


def bag_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with Reader(path) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, bytes(raw)))
        topics = {name: (t.msgtype, t.msgcount) for name, t in r.topics.items()}
    return out, topics


def test_the_fast_path_writes_what_the_rosbags_path_writes(tmp_path, monkeypatch):
    """The sample bag (zstd chunks) replayed twice, and a replay of a replay (the recorded
    outputs renamed): the same topics, types, counts and messages either way."""
    fast = replay.replay_bag(SAMPLE, tmp_path / "fast", progress=False, warn=lambda _: None)
    again_fast = replay.replay_bag(tmp_path / "fast", tmp_path / "again_fast", progress=False, warn=lambda _: None)
    monkeypatch.setattr(replay, "open_indexed", lambda files: None)
    slow = replay.replay_bag(SAMPLE, tmp_path / "slow", progress=False, warn=lambda _: None)
    again_slow = replay.replay_bag(tmp_path / "slow", tmp_path / "again_slow", progress=False, warn=lambda _: None)
    for a, b in ((fast, slow), (again_fast, again_slow)):
        assert a.line().split(";")[0] == b.line().split(";")[0]  # frames, valid, terminations, goals
        assert a.messages == b.messages and a.error is None and abs(a.bag_s - b.bag_s) < 1e-6
    for a, b in (("fast", "slow"), ("again_fast", "again_slow")):
        (ma, ta), (mb, tb) = bag_messages(tmp_path / a), bag_messages(tmp_path / b)
        assert ta == tb
        assert ma == mb
    assert "/recorded/perception/axis" in bag_messages(tmp_path / "again_fast")[1]
    meta = (tmp_path / "fast" / "metadata.yaml").read_text()
    assert replay_splice.WRITER_NAME in meta
    with BagSource(tmp_path / "again_fast") as src:
        assert src.sound and src.storage == "mcap"


def test_the_fast_path_stops_at_a_damaged_chunk_and_says_so(tmp_path):
    """A bag whose chunks carry CRCs (as ``ros2 bag record`` writes them) with one byte flipped
    in a cloud: the part before is replayed, the damage named, the output closed and readable."""
    bag = tmp_path / "crc"
    bag.mkdir()
    shutil.copy(SAMPLE / "tunnelnav_params.yaml", bag)
    with IndexedMcap(SAMPLE / f"{SAMPLE_NAME}.mcap") as m:
        w = SplicedMcapWriter(bag / "crc.mcap", chunk_crc=True)
        for s in m.schemas.values():
            w.add_schema(s)
        for c in m.channels.values():
            w.add_channel(c)
        for cid, t, data in m.messages(list(m.channels)):
            w.write(cid, t, data)
        w.close()
    with IndexedMcap(bag / "crc.mcap") as m:
        victim = m.chunks[len(m.chunks) // 2]
    data = bytearray((bag / "crc.mcap").read_bytes())
    data[victim.offset + victim.length // 2] ^= 0xFF
    (bag / "crc.mcap").write_bytes(bytes(data))
    s = replay.replay_bag(bag / "crc.mcap", tmp_path / "out", progress=False, warn=lambda _: None)
    assert s.error is not None and "fails its CRC" in s.error and s.partial
    whole = replay.replay_bag(SAMPLE, tmp_path / "whole", progress=False, warn=lambda _: None)
    assert 0 < s.stats.frames < whole.stats.frames
    got, _ = bag_messages(tmp_path / "out")
    assert len(got["/perception/debug/points"]) == s.stats.frames
    assert max(t for t, _ in got["/camera/front/points"]) < victim.end_ns


def test_outputs_only_through_the_fast_path(tmp_path, monkeypatch):
    fast = replay.replay_bag(SAMPLE, tmp_path / "fast", progress=False, copy_inputs=False, warn=lambda _: None)
    monkeypatch.setattr(replay, "open_indexed", lambda files: None)
    slow = replay.replay_bag(SAMPLE, tmp_path / "slow", progress=False, copy_inputs=False, warn=lambda _: None)
    assert fast.line().split(";")[0] == slow.line().split(";")[0]
    (ma, ta), (mb, tb) = bag_messages(tmp_path / "fast"), bag_messages(tmp_path / "slow")
    assert ta == tb and set(ta) == set(replay.OUTPUT_TOPICS)
    assert ma == mb


def test_a_compressed_chunk_that_does_not_decompress_stops_the_replay_there(tmp_path):
    bag = tmp_path / "zstd"
    shutil.copytree(SAMPLE, bag)
    mcap = bag / f"{SAMPLE_NAME}.mcap"
    with IndexedMcap(mcap) as m:
        victim = m.chunks[len(m.chunks) // 2]
    data = bytearray(mcap.read_bytes())
    frame = victim.offset + 9 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8  # the zstd frame's magic number
    data[frame] ^= 0xFF
    mcap.write_bytes(bytes(data))
    s = replay.replay_bag(bag, tmp_path / "out", progress=False, warn=lambda _: None)
    assert s.error is not None and f"chunk at offset {victim.offset} does not decompress" in s.error
    assert s.partial and s.stats.frames > 0
    got, _ = bag_messages(tmp_path / "out")  # closed properly, the chunks before the damage in it
    assert max(t for t, _ in got["/camera/front/points"]) < victim.start_ns


def test_an_unfinished_spliced_file_is_salvaged_up_to_its_last_chunk(tmp_path):
    """A replay killed before its summary leaves chunks without an index: BagSource reads them."""
    bag = tmp_path / "killed"
    bag.mkdir()
    with IndexedMcap(SAMPLE / f"{SAMPLE_NAME}.mcap") as m:
        w = SplicedMcapWriter(bag / "killed.mcap")
        for s in m.schemas.values():
            w.add_schema(s)
        for c in m.channels.values():
            w.add_channel(c)
        copied = 0
        for chunk in m.chunks[:3]:
            w.copy_chunk(m, chunk, m.records(chunk))
            copied += sum(m.counts(chunk).values())
        w.add_channel(Channel(99, 1, "/own", "cdr", {}))
        for k in range(4):
            w.write(99, m.chunks[3].start_ns + k, cdr(f"own{k}"))
        w.abort()
    with BagSource(bag) as src:
        got = list(src.messages())
        assert src.salvaged and "no footer" in (src.error or "")
    assert len(got) == copied + 4
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)


def test_random_damage_is_named_never_raised_as_anything_else(tmp_path):
    """400 copies of a small bag with 1-4 random bytes changed, each opened, read and spliced:
    it works, or NotIndexedError / DamagedChunkError says why (replay then takes the rosbags
    path, or names the damage); no other exception escapes."""
    import random

    src = rosbags_file(tmp_path / "in", [("/a", k, f"a{k}" * 50) for k in range(300)]
                       + [("/b", k, "b") for k in range(300)])
    data = src.read_bytes()
    rng = random.Random(7)
    outcomes = {"ok": 0, "named": 0}
    for it in range(400):
        damaged = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            damaged[rng.randrange(len(damaged))] = rng.randrange(256)
        path, out = tmp_path / f"f{it}.mcap", tmp_path / f"o{it}.mcap"
        path.write_bytes(bytes(damaged))
        w = None
        try:
            with IndexedMcap(path) as m:
                w = SplicedMcapWriter(out)
                for s in m.schemas.values():
                    w.add_schema(s)
                for c in m.channels.values():
                    w.add_channel(c)
                for _ in m.messages(list(m.channels), on_chunk=lambda chunk, recs, m=m, w=w: w.copy_chunk(m, chunk,
                                                                                                           recs)):
                    pass
                w.close()
            outcomes["ok"] += 1
        except (NotIndexedError, DamagedChunkError):
            outcomes["named"] += 1
        finally:
            if w is not None:
                w.abort()
            path.unlink()
            out.unlink(missing_ok=True)
    assert outcomes["named"] > 20 and outcomes["ok"] > 20  # both kinds of damage were met
