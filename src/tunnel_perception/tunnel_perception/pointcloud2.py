"""The one sensor_msgs/PointCloud2 codec of TunnelNav: bytes <-> numpy, no per-point Python loop.

Decoding lays a numpy dtype over the message buffer: any field order and offsets, padding
(``point_step`` > 12, ``row_step`` > ``width * point_step``), FLOAT32 or FLOAT64 x/y/z,
organized (``height`` > 1) or not, ``is_bigendian`` honoured. The common layout (three
consecutive FLOAT32 at a 4-byte aligned offset) is a zero-copy strided view of the buffer.

The bytes-level core works on a :class:`CloudLayout` (fields as ``(name, offset, datatype,
count)`` tuples) and needs no ROS message class, so clouds deserialised by ``rosbags`` decode
the same way: :func:`layout_of` only reads the attributes ``fields`` (each with ``name``,
``offset``, ``datatype``, ``count``), ``height``, ``width``, ``point_step``, ``row_step``,
``is_bigendian`` and ``data``, which rclpy and rosbags messages share.

A message whose layout does not fit its data (no x/y/z, a bad datatype, a field beyond
``point_step``, ``row_step`` or ``data`` of the wrong length) raises :class:`CloudFormatError`
and nothing else; perception_node drops it with a throttled warning and counts it.
"""

from __future__ import annotations

import array
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.errors import InputError

# sensor_msgs/PointField datatypes
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPES: dict[int, str] = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4",
                             FLOAT32: "f4", FLOAT64: "f8"}
_NUMPY_TO_DATATYPE = {np.dtype(v).str[1:]: k for k, v in DATATYPES.items()}

#: Largest cloud accepted (points); anything bigger is treated as a corrupt header.
MAX_POINTS = 50_000_000

FieldSpec = tuple[str, int, int, int]  # (name, offset, datatype, count)


class CloudFormatError(InputError):
    """A PointCloud2 whose layout is inconsistent with its data; the message says why."""


@dataclass(frozen=True)
class CloudLayout:
    """The header of a PointCloud2 without its data."""

    fields: tuple[FieldSpec, ...]
    height: int
    width: int
    point_step: int
    row_step: int
    is_bigendian: bool = False

    @property
    def n_points(self) -> int:
        return self.height * self.width


def layout_of(msg: Any) -> CloudLayout:
    """The layout of an rclpy or rosbags PointCloud2 (or any object with the same attributes)."""
    try:
        fields = tuple((str(f.name), int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields)
        return CloudLayout(fields, int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step),
                           bool(msg.is_bigendian))
    except (AttributeError, TypeError, ValueError, OverflowError) as exc:
        raise CloudFormatError(f"not a PointCloud2: {exc}") from None


def _buffer(data: Any) -> np.ndarray:
    """The message data as a flat uint8 array, without copying when it supports the buffer protocol."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8 or data.ndim != 1:
            raise CloudFormatError(f"data must be a flat uint8 array, got {data.dtype} {data.shape}")
        return data
    try:
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
    except (TypeError, ValueError):
        try:
            return np.asarray(data, dtype=np.uint8).reshape(-1)
        except (TypeError, ValueError, OverflowError) as exc:
            raise CloudFormatError(f"data is not a byte buffer: {exc}") from None


def _check(layout: CloudLayout, nbytes: int) -> dict[str, FieldSpec]:
    """Validate the layout against the data size; return the x, y, z field specs."""
    h, w, step, row = layout.height, layout.width, layout.point_step, layout.row_step
    if h < 0 or w < 0:
        raise CloudFormatError(f"negative size {h} x {w}")
    if h * w > MAX_POINTS:
        raise CloudFormatError(f"{h} x {w} points is more than {MAX_POINTS}")
    xyz: dict[str, FieldSpec] = {}
    for f in layout.fields:
        if f[0] in ("x", "y", "z"):
            if f[0] in xyz:
                raise CloudFormatError(f"field '{f[0]}' appears twice")
            xyz[f[0]] = f
    missing = [n for n in ("x", "y", "z") if n not in xyz]
    if missing:
        raise CloudFormatError(f"no field {', '.join(missing)} (fields: {[f[0] for f in layout.fields]})")
    for name, off, dt, count in xyz.values():
        if dt not in (FLOAT32, FLOAT64):
            raise CloudFormatError(f"field '{name}' has datatype {dt}; x, y, z must be FLOAT32 (7) or FLOAT64 (8)")
        if count < 1:
            raise CloudFormatError(f"field '{name}' has count {count}")
        if off < 0 or off + np.dtype(DATATYPES[dt]).itemsize > step:
            raise CloudFormatError(f"field '{name}' at offset {off} does not fit in point_step {step}")
    if h * w == 0:
        if nbytes != row * h and nbytes != 0:
            raise CloudFormatError(f"an empty cloud carries {nbytes} bytes of data")
        return xyz
    if row < w * step:
        raise CloudFormatError(f"row_step {row} < width {w} x point_step {step}")
    if nbytes != row * h:
        raise CloudFormatError(f"data has {nbytes} bytes, row_step {row} x height {h} = {row * h}")
    return xyz


def xyz_image(data: Any, layout: CloudLayout) -> np.ndarray:
    """(height, width, 3) float32 x, y, z of every point, non-finite values left as they are.

    A strided view of ``data`` (no copy) for consecutive native-endian FLOAT32 x, y, z at a
    4-byte aligned offset; a copy otherwise. Raises CloudFormatError."""
    buf = _buffer(data)
    xyz = _check(layout, buf.size)
    h, w, step, row = layout.height, layout.width, layout.point_step, layout.row_step
    if h * w == 0:
        return np.empty((h, w, 3), dtype=np.float32)
    end = ">" if layout.is_bigendian else "<"
    (_, ox, dx, _), (_, oy, dy, _), (_, oz, dz, _) = xyz["x"], xyz["y"], xyz["z"]
    if (dx == dy == dz == FLOAT32 and oy == ox + 4 and oz == ox + 8 and ox % 4 == 0 and step % 4 == 0
            and row % 4 == 0 and buf.ctypes.data % 4 == 0):
        f = buf.view(end + "f4").reshape(h, row // 4)[:, : w * step // 4].reshape(h, w, step // 4)
        v = f[:, :, ox // 4: ox // 4 + 3]
        return v if v.dtype.isnative else v.astype(np.float32)
    dtype = np.dtype({"names": ["x", "y", "z"], "formats": [end + DATATYPES[d] for d in (dx, dy, dz)],
                      "offsets": [ox, oy, oz], "itemsize": step})
    rec = np.ndarray(shape=(h, w), dtype=dtype, buffer=buf, strides=(row, step))
    out = np.empty((h, w, 3), dtype=np.float32)
    out[..., 0] = rec["x"]
    out[..., 1] = rec["y"]
    out[..., 2] = rec["z"]
    return out


def decode_buffer(data: Any, layout: CloudLayout, organized: bool = False) -> np.ndarray:
    """Points of a cloud: ``(N, 3)`` float32 with every non-finite point removed, or with
    ``organized`` the ``(height, width, 3)`` image with NaN where a point is not finite."""
    img = xyz_image(data, layout)
    finite = np.isfinite(img).all(axis=2)
    if organized:
        out = np.array(img, dtype=np.float32, copy=True)
        out[~finite] = np.nan
        return out
    return np.ascontiguousarray(img[finite], dtype=np.float32)


def decode(msg: Any) -> np.ndarray:
    """(N, 3) float32 finite points of a PointCloud2 (rclpy or rosbags). Raises CloudFormatError."""
    return decode_buffer(msg.data if hasattr(msg, "data") else None, layout_of(msg))


def decode_organized(msg: Any) -> np.ndarray:
    """(height, width, 3) float32 image of a PointCloud2, NaN for non-finite points."""
    return decode_buffer(msg.data if hasattr(msg, "data") else None, layout_of(msg), organized=True)


def decode_view(msg: Any) -> np.ndarray:
    """(height, width, 3) float32 x, y, z without copying when possible; non-finite points are
    NOT removed (the perception pipeline's range crop drops them). For the hot path."""
    return xyz_image(msg.data if hasattr(msg, "data") else None, layout_of(msg))


@dataclass(frozen=True)
class CdrField:
    """A sensor_msgs/PointField read from CDR."""

    name: str
    offset: int
    datatype: int
    count: int


@dataclass(frozen=True)
class CdrCloud:
    """A PointCloud2 read from its CDR bytes (a raw rclpy subscription): the header's stamp and
    frame, the attributes :func:`layout_of` reads, and ``data`` as a view of the bytes."""

    sec: int
    nanosec: int
    frame_id: str
    height: int
    width: int
    fields: tuple[CdrField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview
    is_dense: bool


class _CdrReader:
    """Plain CDR (XCDR1) reading with its alignment rule: a primitive of n bytes starts at a
    multiple of n counted from the end of the 4-byte encapsulation header."""

    def __init__(self, raw: memoryview):
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise CloudFormatError("not a CDR message (encapsulation header)")
        self.raw, self.pos = raw, 4
        self.end = "<" if raw[1] == 1 else ">"

    def _take(self, fmt: str, size: int) -> Any:
        self.pos += -(self.pos - 4) % size
        if self.pos + size > len(self.raw):
            raise CloudFormatError("CDR message ends early")
        (value,) = struct.unpack_from(self.end + fmt, self.raw, self.pos)
        self.pos += size
        return value

    def u8(self) -> int:
        return self._take("B", 1)

    def u32(self) -> int:
        return self._take("I", 4)

    def i32(self) -> int:
        return self._take("i", 4)

    def octets(self) -> memoryview:
        n = self.u32()
        if self.pos + n > len(self.raw):
            raise CloudFormatError(f"CDR sequence of {n} bytes runs past the message")
        out = self.raw[self.pos:self.pos + n]
        self.pos += n
        return out

    def string(self) -> str:
        b = self.octets()
        if len(b) == 0 or b[-1] != 0:
            raise CloudFormatError("CDR string without its terminating NUL")
        try:
            return bytes(b[:-1]).decode()
        except UnicodeDecodeError as exc:
            raise CloudFormatError(f"CDR string is not UTF-8: {exc}") from None


#: More fields than this in one cloud is a corrupt header (real clouds have 3-10).
MAX_FIELDS = 1000


def cloud_from_cdr(raw: Any) -> CdrCloud:
    """A PointCloud2 from its CDR serialization (what a ``raw=True`` subscription or a bag
    holds), ``data`` a view of ``raw`` (no copy). Raises CloudFormatError, nothing else."""
    try:
        view = memoryview(raw).cast("B")
    except (TypeError, ValueError) as exc:
        raise CloudFormatError(f"not a byte buffer: {exc}") from None
    r = _CdrReader(view)
    sec, nanosec, frame_id = r.i32(), r.u32(), r.string()
    height, width = r.u32(), r.u32()
    n_fields = r.u32()
    if n_fields > MAX_FIELDS:
        raise CloudFormatError(f"{n_fields} fields")
    fields = tuple(CdrField(r.string(), r.u32(), r.u8(), r.u32()) for _ in range(n_fields))
    is_bigendian = bool(r.u8())
    point_step, row_step = r.u32(), r.u32()
    data = r.octets()
    is_dense = bool(r.u8())
    return CdrCloud(sec, nanosec, frame_id, height, width, fields, is_bigendian, point_step, row_step, data, is_dense)


def encode_buffer(points: np.ndarray, extra: Mapping[str, np.ndarray] | None = None) -> tuple[CloudLayout, bytes]:
    """Layout and bytes of a little-endian cloud with FLOAT32 x, y, z then the ``extra``
    per-point fields (any numeric dtype of PointField). ``points`` is (N, 3) (unorganized,
    height 1) or (H, W, 3) (organized; NaN kept)."""
    pts = np.asarray(points)
    if pts.ndim == 2 and pts.shape[1] == 3:
        h, w = 1, pts.shape[0]
    elif pts.ndim == 3 and pts.shape[2] == 3:
        h, w = pts.shape[0], pts.shape[1]
    else:
        raise InputError(f"points must be N x 3 or H x W x 3, got shape {pts.shape}")
    names, formats, fields = ["x", "y", "z"], ["<f4"] * 3, [("x", 0, FLOAT32, 1), ("y", 4, FLOAT32, 1),
                                                            ("z", 8, FLOAT32, 1)]
    offset = 12
    values = []
    for name, arr in (extra or {}).items():
        a = np.asarray(arr)
        code = _NUMPY_TO_DATATYPE.get(a.dtype.str[1:])
        if code is None or a.size != h * w:
            raise InputError(f"extra field '{name}' must be numeric with one value per point")
        names.append(name)
        formats.append("<" + DATATYPES[code])
        fields.append((name, offset, code, 1))
        offset += a.dtype.itemsize
        values.append(a.reshape(h, w))
    step = offset
    rec = np.empty((h, w), dtype=np.dtype({"names": names, "formats": formats,
                                           "offsets": [f[1] for f in fields], "itemsize": step}))
    flat = pts.reshape(h, w, 3)
    rec["x"], rec["y"], rec["z"] = flat[..., 0], flat[..., 1], flat[..., 2]
    for name, a in zip(names[3:], values, strict=True):
        rec[name] = a
    return CloudLayout(tuple(fields), h, w, step, step * w, False), rec.tobytes()


def encode(points: np.ndarray, frame_id: str, stamp: Any = None,
           extra: Mapping[str, np.ndarray] | None = None) -> Any:
    """A sensor_msgs/PointCloud2 of ``points`` (see :func:`encode_buffer`); ``stamp`` is a
    builtin_interfaces/Time (default: zero). ``is_dense`` is true when every point is finite."""
    from sensor_msgs.msg import PointCloud2, PointField

    layout, data = encode_buffer(points, extra)
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.height, msg.width = layout.height, layout.width
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in layout.fields]
    msg.is_bigendian = False
    msg.point_step, msg.row_step = layout.point_step, layout.row_step
    buf = array.array("B")
    buf.frombytes(data)
    msg.data = buf
    msg.is_dense = bool(np.isfinite(np.asarray(points)).all())
    return msg

