"""The PointCloud2 codec: layouts, endianness, padding, organized clouds, rclpy messages, fuzzing."""

from __future__ import annotations

import array
from types import SimpleNamespace

import numpy as np
import pytest

from tunnel_perception.pointcloud2 import (
    FLOAT32,
    FLOAT64,
    UINT8,
    UINT32,
    CloudFormatError,
    CloudLayout,
    cloud_from_cdr,
    decode,
    decode_buffer,
    decode_organized,
    decode_view,
    encode,
    encode_buffer,
    layout_of,
)


def _pack(points: np.ndarray, order: tuple[str, ...] = ("x", "y", "z"), dtype: str = "f4", big: bool = False,
          pad: int = 0, row_pad: int = 0, leading: int = 0, organized: tuple[int, int] | None = None):
    """A message-like object holding points (N, 3) in an arbitrary layout."""
    end = ">" if big else "<"
    size = np.dtype(dtype).itemsize
    names = [*order, "intensity"]
    offsets = [leading + i * size for i in range(len(order))] + [leading + len(order) * size]
    step = offsets[-1] + 4 + pad
    rec_dtype = np.dtype({"names": names, "formats": [end + dtype] * len(order) + [end + "u4"],
                          "offsets": offsets, "itemsize": step})
    h, w = organized or (1, points.shape[0])
    rec = np.zeros(h * w, dtype=rec_dtype)
    for j, name in enumerate(("x", "y", "z")):
        rec[name] = points[:, j]
    rec["intensity"] = np.arange(h * w)
    rows = rec.tobytes()
    row_step = w * step + row_pad
    data = b"".join(rows[r * w * step:(r + 1) * w * step] + b"\xab" * row_pad for r in range(h))
    code = FLOAT32 if dtype == "f4" else FLOAT64
    fields = [SimpleNamespace(name=n, offset=o, datatype=code, count=1) for n, o in zip(order, offsets, strict=False)]
    fields.append(SimpleNamespace(name="intensity", offset=offsets[-1], datatype=UINT32, count=1))
    return SimpleNamespace(fields=fields, height=h, width=w, point_step=step, row_step=row_step,
                           is_bigendian=big, data=np.frombuffer(data, np.uint8))


@pytest.fixture
def pts() -> np.ndarray:
    rng = np.random.default_rng(3)
    p = rng.normal(0, 3, (48, 3)).astype(np.float32)
    p[5] = np.nan
    p[7, 1] = np.inf
    p[11, 2] = -np.inf
    return p


@pytest.mark.parametrize("order", [("x", "y", "z"), ("z", "x", "y"), ("y", "z", "x")])
@pytest.mark.parametrize("dtype", ["f4", "f8"])
@pytest.mark.parametrize("big", [False, True])
@pytest.mark.parametrize("pad", [0, 3, 16])
def test_any_layout_decodes(pts, order, dtype, big, pad):
    msg = _pack(pts, order=order, dtype=dtype, big=big, pad=pad, leading=4 if pad else 0)
    out = decode(msg)
    finite = np.isfinite(pts).all(axis=1)
    assert out.dtype == np.float32 and out.shape == (int(finite.sum()), 3)
    np.testing.assert_array_equal(out, pts[finite])


def test_organized_with_row_padding(pts):
    msg = _pack(pts, organized=(6, 8), row_pad=12)
    img = decode_organized(msg)
    assert img.shape == (6, 8, 3)
    expected = pts.reshape(6, 8, 3).copy()
    expected[~np.isfinite(expected).all(axis=2)] = np.nan
    np.testing.assert_array_equal(img, expected)
    view = decode_view(msg)  # zero-copy hot path keeps non-finite values
    assert view.shape == (6, 8, 3) and np.shares_memory(view, msg.data)
    np.testing.assert_array_equal(decode(msg), pts[np.isfinite(pts).all(axis=1)])


def test_empty_clouds():
    for h, w in ((0, 0), (1, 0), (0, 5)):
        msg = SimpleNamespace(fields=_pack(np.zeros((1, 3), np.float32)).fields, height=h, width=w, point_step=16,
                              row_step=16 * w, is_bigendian=False, data=b"")
        assert decode(msg).shape == (0, 3)


def test_encode_roundtrip_through_rclpy_message(pts):
    from sensor_msgs.msg import PointCloud2

    labels = np.arange(pts.shape[0], dtype=np.uint8)
    msg = encode(pts, "front_optical", extra={"label": labels})
    assert isinstance(msg, PointCloud2) and msg.header.frame_id == "front_optical"
    assert [f.name for f in msg.fields] == ["x", "y", "z", "label"] and msg.point_step == 13
    assert not msg.is_dense
    np.testing.assert_array_equal(decode(msg), pts[np.isfinite(pts).all(axis=1)])
    layout = layout_of(msg)
    raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(-1, 13)
    np.testing.assert_array_equal(raw[:, 12], labels)
    assert layout.fields[3] == ("label", 12, UINT8, 1)
    organized = encode(pts.reshape(4, 12, 3), "f")
    assert (organized.height, organized.width) == (4, 12)
    assert decode_organized(organized).shape == (4, 12, 3)


@pytest.mark.parametrize(
    "change, why",
    [
        (dict(fields=[]), "no field"),
        (dict(point_step=8), "does not fit"),
        (dict(row_step=10), "row_step"),
        (dict(data=b"\x00" * 7), "bytes"),
        (dict(height=-1), "negative"),
        (dict(width="many"), "not a PointCloud2"),
    ],
)
def test_malformed_messages_raise_cloud_format_error(pts, change, why):
    msg = _pack(pts)
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(CloudFormatError, match=why):
        decode(msg)


def test_wrong_datatype_and_duplicate_fields(pts):
    msg = _pack(pts)
    msg.fields[1].datatype = UINT8
    with pytest.raises(CloudFormatError, match="datatype"):
        decode(msg)
    msg = _pack(pts)
    msg.fields.append(SimpleNamespace(name="x", offset=0, datatype=FLOAT32, count=1))
    with pytest.raises(CloudFormatError, match="twice"):
        decode(msg)


def test_fuzzing_never_lets_another_exception_escape():
    """>= 1000 random and mutated messages: the decoder returns points or raises CloudFormatError."""
    rng = np.random.default_rng(2024)
    base = rng.normal(0, 2, (40, 3)).astype(np.float32)
    outcomes = {"ok": 0, "rejected": 0}
    for i in range(1500):
        msg = _pack(base[: rng.integers(0, 40)], dtype=str(rng.choice(["f4", "f8"])), big=bool(rng.random() < 0.3),
                    pad=int(rng.integers(0, 9)), organized=None)
        kind = i % 6
        if kind == 0:  # random header numbers
            for attr in ("height", "width", "point_step", "row_step"):
                if rng.random() < 0.5:
                    setattr(msg, attr, int(rng.integers(-3, 1 << int(rng.integers(1, 40)))))
        elif kind == 1:  # truncated or extended data
            cut = int(rng.integers(0, max(1, msg.data.size + 8)))
            msg.data = np.concatenate([msg.data, np.zeros(8, np.uint8)])[:cut]
        elif kind == 2:  # random field table
            msg.fields = [SimpleNamespace(name=str(rng.choice(["x", "y", "z", "rgb", ""])),
                                          offset=int(rng.integers(-4, 40)), datatype=int(rng.integers(-1, 11)),
                                          count=int(rng.integers(-1, 3))) for _ in range(int(rng.integers(0, 6)))]
        elif kind == 3:  # random bytes as data, random values everywhere
            msg.data = rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
        elif kind == 4:  # wrong attribute types
            setattr(msg, str(rng.choice(["fields", "data", "height", "is_bigendian"])),
                    [None, "x", 3.5, {"a": 1}, -1][int(rng.integers(0, 5))])
        else:  # a valid message decoding to the right points
            pass
        try:
            out = decode(msg)
            assert out.ndim == 2 and out.shape[1] == 3 and np.isfinite(out).all()
            outcomes["ok"] += 1
        except CloudFormatError:
            outcomes["rejected"] += 1
    assert outcomes["ok"] >= 250 and outcomes["rejected"] >= 500, outcomes


def test_encode_rejects_bad_shapes():
    with pytest.raises(ValueError):
        encode_buffer(np.zeros((4, 2)))
    layout, data = encode_buffer(np.zeros((0, 3), np.float32))
    assert isinstance(layout, CloudLayout) and data == b""
    assert decode_buffer(data, layout).shape == (0, 3)
    buf = array.array("B")
    assert decode_buffer(buf, layout).shape == (0, 3)


@pytest.mark.parametrize("shape", [(48, 3), (6, 8, 3), (0, 3)])
@pytest.mark.parametrize("frame", ["front_optical", "", "kamera_\u00e9"])
def test_cdr_clouds_read_as_rclpy_serialises_them(pts, shape, frame):
    """cloud_from_cdr of rclpy's serialization: the same header, layout and points, ``data`` a
    view of the bytes (the zero-copy path of decode_view applies)."""
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message

    points = pts[: int(np.prod(shape[:-1]))].reshape(shape)
    msg = encode(points, frame, Time(sec=1_700_000_123, nanosec=456_789),
                 extra={"intensity": np.arange(points.size // 3, dtype=np.float32)})
    raw = serialize_message(msg)
    got = cloud_from_cdr(raw)
    assert (got.sec, got.nanosec, got.frame_id) == (1_700_000_123, 456_789, frame)
    assert layout_of(got) == layout_of(msg)
    assert got.is_dense == msg.is_dense and bytes(got.data) == bytes(msg.data)
    np.testing.assert_array_equal(decode_view(got), decode_view(msg))
    if points.size:
        assert np.shares_memory(decode_view(got), np.frombuffer(raw, np.uint8))


def test_cdr_fuzzing_never_lets_another_exception_escape(pts):
    """1,000 truncated, bit-flipped and random CDR buffers: a cloud or CloudFormatError."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(7)
    good = bytearray(serialize_message(encode(pts, "front_optical")))
    outcomes = {"ok": 0, "rejected": 0}
    for i in range(1000):
        raw = bytearray(good)
        kind = i % 4
        if kind == 0:
            raw = raw[: int(rng.integers(0, len(raw)))]
        elif kind == 1:
            for _ in range(int(rng.integers(1, 6))):
                raw[int(rng.integers(0, 120))] ^= 1 << int(rng.integers(0, 8))
        elif kind == 2:
            raw = bytearray(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes())
            if rng.random() < 0.5 and len(raw) >= 2:
                raw[0:2] = b"\x00\x01"
        try:
            cloud = cloud_from_cdr(bytes(raw))
            decode_view(cloud)
            outcomes["ok"] += 1
        except CloudFormatError:
            outcomes["rejected"] += 1
    assert outcomes["ok"] >= 250 and outcomes["rejected"] >= 400, outcomes
    with pytest.raises(CloudFormatError):
        cloud_from_cdr(None)
