"""A fault-injecting MAVLink proxy (``tvpomdp-hil proxy``) for link-fault tests.

It sits between a GCS/controller (``--listen`` side) and an autopilot (``--forward`` side), splits
each direction's byte stream into whole MAVLink frames (:mod:`.framing`) and applies seeded faults
per direction (:mod:`.faults`): loss, latency ± jitter, duplication, reordering and outage windows
act on whole frames; corruption flips bits at a per-bit error rate. Frames are forwarded as the
exact bytes received, never re-encoded, so MAVLink 2 signatures survive. Counters per direction
(:class:`~.faults.DirectionStats`) are printed on exit and written as JSON (:mod:`.server`).
Sockets are opened in :mod:`.endpoints` (and why not through ``connect``).
"""

from __future__ import annotations

from tvpomdp_hil.proxy.faults import (
    DIRECTIONS,
    DirectionFaults,
    DirectionStats,
    FaultChannel,
    FaultConfig,
    Outage,
    build_config,
    new_channels,
)
from tvpomdp_hil.proxy.framing import Framer, Unit
from tvpomdp_hil.proxy.server import Proxy, ProxyOptions, format_stats

__all__ = [
    "DIRECTIONS", "DirectionFaults", "DirectionStats", "FaultChannel", "FaultConfig", "Framer", "Outage", "Proxy",
    "ProxyOptions", "Unit", "build_config", "format_stats", "new_channels",
]
