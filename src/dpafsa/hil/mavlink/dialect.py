"""The MAVLink dialect of every HIL link: pymavlink's *common* dialect, MAVLink 2.

The one place :mod:`dpafsa.hil` imports pymavlink's message definitions;
everything else takes ``mavlink`` (message ids, enums, ``MAVLink_*_message``
classes, ``CRC_EXTRA`` of each message) from here.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 for anything that goes through mavutil

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink"]
