"""The one MAVLink dialect this project speaks: MAVLink 2, ``ardupilotmega``.

pymavlink keeps its protocol version and dialect in process-global state: ``mavutil`` picks the
dialect module at import time from the ``MAVLINK_DIALECT`` and ``MAVLINK20`` environment variables
(default ``all`` and MAVLink 1), and a link that receives its first MAVLink 2 byte sets
``MAVLINK20=1`` and reloads the dialect for the whole process. Code that relies on whatever happens
to be loaded therefore behaves differently depending on import order and on the first packet.

We pin both, once, here:

* the codec imports ``pymavlink.dialects.v20.ardupilotmega`` directly, so it never depends on the
  environment;
* :func:`mavutil` sets the two variables *before* the first ``mavutil`` import and then calls
  ``set_dialect`` explicitly, so any other pymavlink user in the process (a test peer, the SITL)
  sees the same dialect;
* :class:`~tvpomdp_hil.mav.link.Link` parses and packs with its own ``ardupilotmega.MAVLink``
  instance and never calls ``mavutil``'s ``recv_msg``, so the auto-switch never runs on our links.
"""

from __future__ import annotations

import os
from types import ModuleType

from pymavlink.dialects.v20 import ardupilotmega as mavlink

DIALECT = "ardupilotmega"

_mavutil: ModuleType | None = None


def mavutil() -> ModuleType:
    """Return pymavlink's ``mavutil`` with MAVLink 2 + ardupilotmega forced (idempotent)."""
    global _mavutil
    if _mavutil is None:
        os.environ["MAVLINK20"] = "1"
        os.environ["MAVLINK_DIALECT"] = DIALECT
        from pymavlink import mavutil as mu

        mu.set_dialect(DIALECT)
        _mavutil = mu
    return _mavutil


def new_parser(source_system: int = 255, source_component: int = 190) -> mavlink.MAVLink:
    """A fresh MAVLink 2 packer/parser that turns corrupt input into BAD_DATA instead of raising."""
    mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
    mav.robust_parsing = True
    return mav


__all__ = ["DIALECT", "mavlink", "mavutil", "new_parser"]
