"""The one place the SITL binds pymavlink: MAVLink 2 with the ardupilotmega dialect.

The dialect module is imported directly (not through ``mavutil``), so the SITL never touches
pymavlink's process-global dialect selection.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["mavlink", "new_codec"]


def new_codec(src_system: int = 1, src_component: int = 1) -> mavlink.MAVLink:
    """An encoder/decoder with its own sequence counter; robust parsing never raises on bad bytes."""
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav
