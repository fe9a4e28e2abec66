"""tvpomdp-hil: a MAVLink hardware-in-the-loop controller for vehicles whose dynamics drift.

The pure core (schedules, model, belief, estimation, planning) takes time, parameters and a
``numpy.random.Generator`` explicitly and does no I/O. The edges (MAVLink links, MCAP logs, CLI)
live in their own modules and are the only places that touch sockets, serial ports or files.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
