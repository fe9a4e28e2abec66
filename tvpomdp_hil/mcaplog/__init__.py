"""MCAP run logs: a crash-safe writer, a truncation-tolerant reader, recovery, topics and schemas."""

from __future__ import annotations

from tvpomdp_hil.mcaplog import schemas, topics
from tvpomdp_hil.mcaplog.reader import (
    ChannelInfo,
    LogReader,
    LogRecord,
    RecoverReport,
    decode_metadata_value,
    read_log,
    recover,
)
from tvpomdp_hil.mcaplog.schemas import (
    location_fix,
    location_fix_from,
    log_entry,
    log_level_from_mav_severity,
    stamp,
)
from tvpomdp_hil.mcaplog.writer import LogWriter

__all__ = [
    "ChannelInfo", "LogReader", "LogRecord", "LogWriter", "RecoverReport", "decode_metadata_value",
    "location_fix", "location_fix_from", "log_entry", "log_level_from_mav_severity", "read_log", "recover", "schemas", "stamp",
    "topics",
]
