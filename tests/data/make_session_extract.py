"""Write the ``/mavlink/in`` channel (and the run's metadata) of a controller log to a smaller MCAP.

The regression tests replay only what the vehicle sent. ``ardurover-motorboat-session.mavlink-in.mcap``
was made with it from ``controller-run-motorboat-east10.mcap`` (660 kB, unchunked → 166 kB); the PX4
session is kept whole, as its extract is hardly smaller (3.9 of 4.0 MB, already zstd). Usage::

    python tests/data/make_session_extract.py SOURCE.mcap DEST.mcap
"""

from __future__ import annotations

import sys

from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.mcaplog.topics import MAVLINK_IN
from tvpomdp_hil.mcaplog.writer import LogWriter

KEPT_METADATA = ("run", "origin", "mission", "safety", "summary")


def extract(source: str, dest: str) -> int:
    """Copy ``/mavlink/in`` frames with their log times, and the metadata a replay needs; return frames."""
    reader = LogReader(source, topics=[MAVLINK_IN])
    n = 0
    with LogWriter(dest, chunked=True, compression="zstd") as out:
        for rec in reader:
            out.write_mavlink("in", rec.data, rec.log_time_ns)
            n += 1
        for name in KEPT_METADATA:
            if name in reader.metadata:
                out.add_metadata(f"source_{name}", reader.metadata[name])
    return n


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    print(f"{extract(sys.argv[1], sys.argv[2])} frames -> {sys.argv[2]}")
