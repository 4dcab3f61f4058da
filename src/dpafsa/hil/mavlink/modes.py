"""Autopilot identifiers, flight modes and setpoint type masks: decoded here, once.

Checked against the MAVLink common XML and the PX4 and ArduPilot documentation.
PX4 packs its mode into ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``
(``union px4_custom_mode``); ArduCopter's ``custom_mode`` is its flight mode
number.  Both the companion (which reads the vehicles' heartbeats) and the
simulated autopilot (which writes them) decode modes with these functions.
"""

from __future__ import annotations

from dpafsa.hil.mavlink.dialect import mavlink

AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4  # 12
AUTOPILOT_ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
AUTOPILOT_INVALID = mavlink.MAV_AUTOPILOT_INVALID  # 8: not an autopilot (companion, GCS)
MODE_FLAG_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
MODE_FLAG_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128

# PX4: custom_mode = main_mode << 16 | sub_mode << 24 (union px4_custom_mode)
PX4_MAIN_MANUAL = 1
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_LAND = 6

# ArduCopter flight mode numbers (custom_mode)
APM_STABILIZE = 0
APM_GUIDED = 4
APM_LOITER = 5
APM_LAND = 9
APM_BRAKE = 17

#: SET_POSITION_TARGET_LOCAL_NED type_mask: velocity only (ignore position,
#: acceleration, yaw and yaw rate) = 0b110111000111.
TYPE_MASK_VELOCITY = 3527
#: velocity + yaw (ignore position, acceleration and yaw rate) = 0b100111000111.
TYPE_MASK_VELOCITY_YAW = 2503
_TM_POS = 0b111
_TM_VEL = 0b111000
_TM_ACC = 0b111000000
_TM_YAW = 1024

MSG_ID_BAD_DATA = -1  # pymavlink's id for MAVLink_bad_data


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT/SET_MODE custom_mode for PX4 (``union px4_custom_mode``)."""
    return (int(main_mode) & 0xFF) << 16 | (int(sub_mode) & 0xFF) << 24


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


def type_mask_fields(type_mask: int) -> dict[str, bool]:
    """Which parts of a SET_POSITION_TARGET_* message are *used* (bits clear)."""
    return {
        "position": (type_mask & _TM_POS) == 0,
        "velocity": (type_mask & _TM_VEL) == 0,
        "acceleration": (type_mask & _TM_ACC) == 0,
        "yaw": (type_mask & _TM_YAW) == 0,
    }


#: ``custom_mode`` names, for logs and statistics
PX4_MODE_NAMES = {
    (PX4_MAIN_MANUAL, 0): "MANUAL",
    (PX4_MAIN_POSCTL, 0): "POSCTL",
    (PX4_MAIN_OFFBOARD, 0): "OFFBOARD",
    (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF): "AUTO.TAKEOFF",
    (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER): "AUTO.LOITER",
    (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND): "AUTO.LAND",
    (PX4_MAIN_AUTO, 0): "AUTO",
}
APM_MODE_NAMES = {
    APM_STABILIZE: "STABILIZE",
    APM_GUIDED: "GUIDED",
    APM_LOITER: "LOITER",
    APM_LAND: "LAND",
    APM_BRAKE: "BRAKE",
}


def is_offboard(autopilot: int | None, custom_mode: int) -> bool:
    """Whether ``custom_mode`` is the external-setpoint mode: PX4 OFFBOARD, ArduCopter GUIDED."""
    if autopilot == AUTOPILOT_PX4:
        return px4_mode_parts(custom_mode)[0] == PX4_MAIN_OFFBOARD
    return int(custom_mode) == APM_GUIDED


def offboard_mode_params(autopilot: int | None) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE param1-3 that select :func:`is_offboard`'s mode."""
    if autopilot == AUTOPILOT_PX4:
        return (float(MODE_FLAG_CUSTOM), float(PX4_MAIN_OFFBOARD), 0.0)
    return (float(MODE_FLAG_CUSTOM), float(APM_GUIDED), 0.0)


def hold_mode_params(autopilot: int | None) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE param1-3 for holding position: PX4 AUTO.LOITER, ArduCopter LOITER."""
    if autopilot == AUTOPILOT_PX4:
        return (float(MODE_FLAG_CUSTOM), float(PX4_MAIN_AUTO), float(PX4_SUB_AUTO_LOITER))
    return (float(MODE_FLAG_CUSTOM), float(APM_LOITER), 0.0)


def mode_name(autopilot: int | None, custom_mode: int) -> str:
    """Readable name of a ``custom_mode`` of this autopilot."""
    if autopilot == AUTOPILOT_PX4:
        main, sub = px4_mode_parts(custom_mode)
        return PX4_MODE_NAMES.get((main, sub), f"main {main} sub {sub}")
    return APM_MODE_NAMES.get(int(custom_mode), f"mode {custom_mode}")
