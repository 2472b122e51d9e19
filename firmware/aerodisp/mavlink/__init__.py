"""MAVLink for aerodisp: the autopilot link, time sync, tagging, camera component, downlink.

pymavlink chooses its wire version and dialect from the environment at import time, so this
package sets both before anything imports it. Every module imports pymavlink through here:

    from aerodisp.mavlink import mavutil, mavlink2
"""

from __future__ import annotations

import os

# Any value of MAVLINK20 (even "0") turns MAVLink2 on; without MAVLINK_DIALECT it would be "all".
os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

# Every MAV_RESULT this dialect knows, by code (ACCEPTED, DENIED, ..., IN_PROGRESS, COMMAND_INT_ONLY):
# the one table the camera's ACK counters and the ground's ACK display read.
RESULT_NAMES = {getattr(mavlink2, n): n.removeprefix("MAV_RESULT_") for n in dir(mavlink2)
                if n.startswith("MAV_RESULT_") and n != "MAV_RESULT_ENUM_END"}

__all__ = ["mavutil", "mavlink2", "RESULT_NAMES"]
