"""Parameters of mavlink_bridge_node (one :class:`ParamSet`) and the :class:`BridgeConfig` built from them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tunnel_common.params import Param, ParamSet, require
from tunnel_mavlink_bridge.fcu_url import parse_fcu_url
from tunnel_mavlink_bridge.link import LinkConfig
from tunnel_mavlink_bridge.telemetry import POSE_SOURCES
from tunnel_mavlink_bridge.vision import VISION_MESSAGES, VISION_TYPES
from tunnel_mavlink_bridge.wire import load_signing_key

AUTOPILOTS = ("auto", "px4", "ardupilot")
EKF_ORIGIN_POLICIES = ("auto", "always", "never")
#: ArduPilot SITL's default location (CMAC, Canberra): the documented default EKF origin.
DEFAULT_ORIGIN = (-35.363261, 149.165230, 584.0)

BRIDGE_PARAMS = ParamSet(
    "mavlink bridge",
    (
        Param("fcu_url", "udpin:127.0.0.1:14540", "flight controller: /dev/ttyACM0,921600, udpin:HOST:PORT, "
              "udpout:HOST:PORT or tcp:HOST:PORT"),
        Param("autopilot", "auto", "flight stack personality (auto = from the first FCU HEARTBEAT's autopilot field)",
              choices=AUTOPILOTS),
        Param("ekf_origin", "auto", "send SET_GPS_GLOBAL_ORIGIN + MAV_CMD_DO_SET_HOME at link-up: auto = ArduPilot "
              "without an origin (vision-only), always, never", choices=EKF_ORIGIN_POLICIES),
        Param("origin_latitude", DEFAULT_ORIGIN[0], "EKF origin / home latitude (vision-only flight)", "deg",
              at_least=-90.0, at_most=90.0),
        Param("origin_longitude", DEFAULT_ORIGIN[1], "EKF origin / home longitude", "deg", at_least=-180.0,
              at_most=180.0),
        Param("origin_altitude", DEFAULT_ORIGIN[2], "EKF origin / home altitude above mean sea level", "m",
              at_least=-500.0, at_most=10000.0),
        Param("ardupilot_thrust_option", True, "ArduPilot: set GUID_OPTIONS bit 3 (thrust is thrust, not a climb "
              "rate) before GUIDED_NOGPS; false = refuse GUIDED_NOGPS while the bit is clear"),
        Param("system_id", 1, "our MAVLink system id (a companion shares the vehicle's)", at_least=1, at_most=255),
        Param("component_id", 191, "our MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)", at_least=1,
              at_most=255),
        Param("target_system", 0, "FCU system id (0 = from its first heartbeat)", at_least=0, at_most=255),
        Param("target_component", 0, "FCU component id (0 = from its first heartbeat)", at_least=0, at_most=255),
        Param("link_timeout", 1.0, "link lost when no FCU message arrives for this long", "s", greater_than=0.05,
              at_most=30.0),
        Param("heartbeat_timeout", 5.0, "link lost when no FCU HEARTBEAT arrives for this long (PX4 sends 1 Hz)",
              "s", greater_than=1.0, at_most=60.0),
        Param("setpoint_rate", 100.0, "SET_ATTITUDE_TARGET stream rate (the paper: 100 Hz)", "Hz", at_least=5.0,
              at_most=500.0),
        Param("setpoint_timeout", 0.25, "stop streaming when the newest /control/setpoint is older", "s",
              greater_than=0.0, at_most=5.0),
        Param("max_thrust", 0.75, "normalised thrust is clamped to [0, max_thrust]", greater_than=0.0, at_most=1.0),
        Param("command_timeout", 0.5, "wait this long for a COMMAND_ACK before re-sending", "s", greater_than=0.0,
              at_most=10.0),
        Param("command_retries", 3, "tries of a command before giving up", at_least=1, at_most=20),
        Param("telemetry_rate", 50.0, "requested rate of the pose streams", "Hz", greater_than=0.0, at_most=250.0),
        Param("status_rate", 2.0, "requested rate of SYS_STATUS, EXTENDED_SYS_STATE, ESTIMATOR_STATUS", "Hz",
              greater_than=0.0, at_most=50.0),
        Param("pose_source", "local_position", "LOCAL_POSITION_NED + ATTITUDE_QUATERNION, or ODOMETRY",
              choices=POSE_SOURCES),
        Param("vision_topic", "", "visual odometry of base_link in map to send to the FCU (vision_type); '' = none"),
        Param("vision_type", "pose", "vision_topic's type: 'pose' = geometry_msgs/PoseStamped; 'odometry' = "
              "nav_msgs/Odometry (a VIO driver's, e.g. the T265's odom/sample), whose velocity is sent too",
              choices=VISION_TYPES),
        Param("vision_message", "odometry", "how vision poses are sent", choices=VISION_MESSAGES),
        Param("vision_rate", 30.0, "largest rate of vision messages (PX4 wants 30-50 Hz)", "Hz", greater_than=0.0,
              at_most=50.0),
        Param("vision_position_std", [0.05, 0.05, 0.05], "vision position standard deviation (map x, y, z)", "m",
              length=3, greater_than=0.0),
        Param("vision_angle_std", [0.05, 0.05, 0.05], "vision attitude standard deviation (roll, pitch, yaw)", "rad",
              length=3, greater_than=0.0),
        Param("vision_velocity_std", 0.05, "vision velocity standard deviation (vision_type odometry)", "m/s",
              greater_than=0.0),
        Param("takeoff_altitude", 1.0, "/vehicle/takeoff climbs this far above home", "m", greater_than=0.0,
              at_most=100.0),
        Param("truth_topic", "", "SITL only: publish the simulator's ground truth (PX4 SIH HIL_STATE_QUATERNION, "
              "ArduPilot SIM_STATE) here as a nav_msgs/Odometry in a local ENU frame from its first fix; '' = off"),
        Param("truth_rate", 50.0, "requested rate of the ground-truth stream (truth_topic)", "Hz", greater_than=0.0,
              at_most=250.0),
        Param("signing_key_file", "", "MAVLink 2 signing key (32 bytes, 64 hex digits or a passphrase); '' = off"),
        Param("signing_link_id", 1, "MAVLink 2 signing link id", at_least=0, at_most=255),
        Param("frame_id", "map", "frame of /vehicle/pose and /vehicle/velocity"),
    ),
    relations=(
        lambda p: require(p["heartbeat_timeout"] >= p["link_timeout"],
                          "heartbeat_timeout must be at least link_timeout"),
        lambda p: require(1.0 / p["setpoint_rate"] < p["setpoint_timeout"],
                          "setpoint_timeout must exceed one setpoint period (1 / setpoint_rate)"),
    ),
)


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the bridge core needs (no ROS): built from validated parameters."""

    link: LinkConfig
    autopilot: str = "auto"
    ekf_origin: str = "auto"
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    ardupilot_thrust_option: bool = True
    setpoint_rate: float = 100.0
    setpoint_timeout: float = 0.25
    max_thrust: float = 0.75
    command_timeout: float = 0.5
    command_retries: int = 3
    telemetry_rate: float = 50.0
    status_rate: float = 2.0
    pose_source: str = "local_position"
    vision_message: str = "odometry"
    vision_rate: float = 30.0
    vision_position_std: tuple[float, float, float] = (0.05, 0.05, 0.05)
    vision_angle_std: tuple[float, float, float] = (0.05, 0.05, 0.05)
    vision_velocity_std: float = 0.05
    takeoff_altitude: float = 1.0
    truth_rate: float = 0.0  # SITL ground truth requested at this rate (0 = not requested)

    @classmethod
    def from_params(cls, values: dict[str, Any] | None = None) -> BridgeConfig:
        """Validate ``values`` through BRIDGE_PARAMS (raises ParameterError/InputError); ROS-only
        parameters (vision_topic, vision_type, frame_id) are ignored here; the truth stream is requested
        when truth_topic is set."""
        p = BRIDGE_PARAMS.validate(values or {})
        key = load_signing_key(p["signing_key_file"]) if p["signing_key_file"] else None
        link = LinkConfig(url=parse_fcu_url(p["fcu_url"]), system_id=p["system_id"], component_id=p["component_id"],
                          target_system=p["target_system"], target_component=p["target_component"],
                          link_timeout=p["link_timeout"], heartbeat_timeout=p["heartbeat_timeout"], signing_key=key,
                          signing_link_id=p["signing_link_id"])
        return cls(link=link, autopilot=p["autopilot"], ekf_origin=p["ekf_origin"],
                   origin=(p["origin_latitude"], p["origin_longitude"], p["origin_altitude"]),
                   ardupilot_thrust_option=p["ardupilot_thrust_option"], setpoint_rate=p["setpoint_rate"],
                   setpoint_timeout=p["setpoint_timeout"], max_thrust=p["max_thrust"],
                   command_timeout=p["command_timeout"], command_retries=p["command_retries"],
                   telemetry_rate=p["telemetry_rate"], status_rate=p["status_rate"], pose_source=p["pose_source"],
                   vision_message=p["vision_message"], vision_rate=p["vision_rate"],
                   vision_position_std=tuple(p["vision_position_std"]), vision_angle_std=tuple(p["vision_angle_std"]),
                   vision_velocity_std=p["vision_velocity_std"],
                   takeoff_altitude=p["takeoff_altitude"], truth_rate=p["truth_rate"] if p["truth_topic"] else 0.0)
