"""Camera rigs: which depth cameras the vehicle carries and where (static camera -> base_link).

A rig file (``config/rigs/*.yaml``) lists the cameras by name::

    name: rig2_d435_l515
    description: the paper's second configuration (Fig. 8b)
    cameras:
      front:
        model: D435                      # a tunnel_sim.depth_camera preset (simulation)
        topic: /camera/front/points      # default /camera/<name>/points
        frame: front_optical             # default <name>_optical
        translation: [0.12, 0.0, 0.02]   # m, the camera in base_link
        rotation: [0.0, 0.35, 0.0]       # the camera body in base_link: roll, pitch, yaw (rad)
                                         # or a quaternion [x, y, z, w]

``rotation`` is the orientation of the camera *body* frame ``<name>_link`` (REP-103: x along
the optical axis, y left, z up), so [0, 0, 0] looks straight ahead and a positive pitch looks
down (FLU). The cloud itself is in ``<name>_optical`` (z forward, x right, y down), which is
``<name>_link`` rotated by the fixed :data:`R_LINK_OPTICAL`, as every ROS camera driver does.
Instead of ``rotation`` a camera may give ``optical_rotation``: the orientation of
``<name>_optical`` in base_link directly (what a tf lookup of the optical frame returns).

The same cameras become perception_node parameters (:func:`rig_parameters`)::

    cameras: [front, up]
    front.topic / front.frame / front.model / front.translation / front.rotation / front.optical_rotation

and :func:`mounts_from_parameters` turns them back into :class:`CameraMount` s. Bad values
(a malformed or non-unit rotation, a bad name) raise InputError with one clear line.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import matrix_to_quat, rotation_from_spec
from tunnel_common.params import Param, ParamSet

#: Axes of ``<name>_optical`` in ``<name>_link``: optical z = link x (forward), optical x =
#: -link y (right), optical y = -link z (down). Equals rpy (-pi/2, 0, -pi/2).
R_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_CAMERA_KEYS = {"model", "topic", "frame", "translation", "rotation", "optical_rotation"}


@dataclass(frozen=True)
class CameraMount:
    """One camera of a rig: where its cloud arrives and how its optical frame sits in base_link
    (``p_base = R_base_optical @ p_optical + t_base_optical``)."""

    name: str
    model: str
    topic: str
    frame: str
    t_base_optical: np.ndarray  # (3,) m
    R_base_optical: np.ndarray  # (3, 3)

    @property
    def R_base_link(self) -> np.ndarray:  # noqa: N802 (R for a rotation matrix, as in the paper)
        """Orientation of the camera body frame ``<name>_link`` in base_link."""
        return self.R_base_optical @ R_LINK_OPTICAL.T

    @property
    def quat_base_optical(self) -> np.ndarray:
        return matrix_to_quat(self.R_base_optical)


@dataclass(frozen=True)
class Rig:
    name: str
    description: str
    cameras: tuple[CameraMount, ...]

    def camera(self, name: str) -> CameraMount:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)


def _vector(value: Any, n: tuple[int, ...], what: str) -> list[float]:
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) not in n:
        raise InputError(f"{what} must be a list of {' or '.join(map(str, n))} numbers, got {value!r}")
    try:
        out = [float(x) for x in value]
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers, got {value!r}") from None
    if not all(math.isfinite(x) for x in out):
        raise InputError(f"{what} must be finite, got {out}")
    return out


def make_mount(name: str, model: str = "D435", topic: str | None = None, frame: str | None = None,
               translation: Any = (0.0, 0.0, 0.0), rotation: Any = (0.0, 0.0, 0.0),
               optical_rotation: Any = None) -> CameraMount:
    """A validated CameraMount. ``rotation`` is the camera body (``<name>_link``) orientation,
    ``optical_rotation`` (if given, it wins) the optical frame's; either as a quaternion
    [x, y, z, w] or roll-pitch-yaw in radians."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise InputError(f"camera name {name!r} must start with a letter and hold only letters, digits and _")
    topic = topic or f"/camera/{name}/points"
    frame = frame or f"{name}_optical"
    for what, v in (("topic", topic), ("frame", frame), ("model", model)):
        if not isinstance(v, str) or not v.strip():
            raise InputError(f"camera '{name}': {what} must be a non-empty string, got {v!r}")
    t = np.array(_vector(translation, (3,), f"camera '{name}' translation"))
    if optical_rotation is not None and len(optical_rotation):
        spec = _vector(optical_rotation, (3, 4), f"camera '{name}' optical_rotation")
        R = rotation_from_spec(spec, f"camera '{name}' optical_rotation")
    else:
        spec = _vector(rotation, (3, 4), f"camera '{name}' rotation")
        R = rotation_from_spec(spec, f"camera '{name}' rotation") @ R_LINK_OPTICAL
    return CameraMount(name, model, topic, frame, t, R)


def rig_from_dict(data: Any, source: str = "rig") -> Rig:
    """A Rig from the parsed YAML of a rig file (module docstring)."""
    if not isinstance(data, Mapping) or not isinstance(data.get("cameras"), Mapping) or not data["cameras"]:
        raise InputError(f"{source}: needs a 'cameras' mapping with at least one camera")
    mounts = []
    for name, spec in data["cameras"].items():
        if not isinstance(spec, Mapping):
            raise InputError(f"{source}: camera '{name}' must be a mapping of {sorted(_CAMERA_KEYS)}")
        unknown = set(spec) - _CAMERA_KEYS
        if unknown:
            raise InputError(f"{source}: camera '{name}' has unknown keys {sorted(unknown)} "
                             f"(known: {sorted(_CAMERA_KEYS)})")
        if "rotation" in spec and "optical_rotation" in spec:
            raise InputError(f"{source}: camera '{name}' gives both rotation and optical_rotation: choose one")
        mounts.append(make_mount(str(name), **{k: spec[k] for k in spec}))
    topics = [m.topic for m in mounts]
    if len(set(topics)) != len(topics):
        raise InputError(f"{source}: two cameras share a topic ({topics})")
    return Rig(str(data.get("name", Path(source).stem)), str(data.get("description", "")), tuple(mounts))


def load_rig(path: str | Path, search_dirs: tuple[Path, ...] = ()) -> Rig:
    """Read a rig file: a path, or a name looked up as ``<dir>/<name>.yaml`` in search_dirs
    (e.g. ``config/rigs``)."""
    import yaml

    p = Path(path)
    if not p.is_file():
        for d in search_dirs:
            cand = Path(d) / f"{path}.yaml"
            if cand.is_file():
                p = cand
                break
        else:
            raise InputError(f"rig file {path} not found")
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read rig file {p}: {str(exc).splitlines()[0]}") from None
    return rig_from_dict(data, str(p))


def camera_param_set(name: str) -> ParamSet:
    """The perception_node parameters of one camera, ``<name>.topic`` etc."""
    return ParamSet(f"camera {name}", (
        Param(f"{name}.topic", f"/camera/{name}/points", "PointCloud2 topic of this camera"),
        Param(f"{name}.frame", f"{name}_optical", "frame_id of its clouds (the optical frame)"),
        Param(f"{name}.model", "D435", "camera model preset (simulation)"),
        Param(f"{name}.translation", [0.0, 0.0, 0.0], "camera position in base_link", "m", length=3),
        Param(f"{name}.rotation", [0.0, 0.0, 0.0], "camera body (<name>_link, x forward) orientation in "
              "base_link: roll, pitch, yaw [rad] or quaternion x, y, z, w", min_length=3),
        Param(f"{name}.optical_rotation", [], "instead of rotation: the optical frame's orientation in "
              "base_link (rpy or quaternion); empty = use rotation"),
    ))


#: The node parameter listing the camera names.
CAMERAS_PARAM = Param("cameras", ["front"], "names of the cameras; each has <name>.topic, .translation, .rotation")


def mounts_from_parameters(values: Mapping[str, Any], names: list[str]) -> tuple[CameraMount, ...]:
    """CameraMounts from validated node parameters (see :func:`camera_param_set`)."""
    if len(set(names)) != len(names) or not names:
        raise InputError(f"parameter 'cameras' = {names} must list distinct camera names")
    mounts = tuple(make_mount(n, values[f"{n}.model"], values[f"{n}.topic"], values[f"{n}.frame"],
                              values[f"{n}.translation"], values[f"{n}.rotation"],
                              values[f"{n}.optical_rotation"]) for n in names)
    topics = [m.topic for m in mounts]
    if len(set(topics)) != len(topics):
        raise InputError(f"two cameras share a topic ({topics})")
    return mounts


def rig_parameters(rig: Rig) -> dict[str, Any]:
    """perception_node parameters for a rig (what the orchestrator sets from config/rigs)."""
    out: dict[str, Any] = {"cameras": [c.name for c in rig.cameras]}
    for c in rig.cameras:
        out[f"{c.name}.topic"] = c.topic
        out[f"{c.name}.frame"] = c.frame
        out[f"{c.name}.model"] = c.model
        out[f"{c.name}.translation"] = [float(x) for x in c.t_base_optical]
        out[f"{c.name}.rotation"] = [float(x) for x in matrix_to_quat(c.R_base_link)]
    return out
