"""The MAVLink mission protocol (mission, fence and rally), as ArduPilot answers it.

- Download: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST(seq) →
  MISSION_ITEM_INT / MISSION_ITEM; the GCS's MISSION_ACK ends it.
- Upload: MISSION_COUNT → MISSION_REQUEST(0) … each MISSION_ITEM(_INT) answered by the next request,
  the last by MISSION_ACK(ACCEPTED); re-requested after 1 s of silence, abandoned after 8 s.
- MISSION_CLEAR_ALL → MISSION_ACK; MISSION_SET_CURRENT → MISSION_CURRENT.
- Mission item 0 is always home (ArduPilot's convention); a MISSION_ITEM(_INT) with ``current=2``
  is a guided "fly to here" (accepted only in GUIDED).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .mavlink import mavlink

MISSION, FENCE, RALLY = 0, 1, 2
NAV_WAYPOINT = 16
GLOBAL_FRAMES_INT = (5, 6, 11)  # GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT
ACK_ACCEPTED, ACK_ERROR, ACK_UNSUPPORTED_FRAME, ACK_INVALID_SEQUENCE, ACK_DENIED = 0, 1, 2, 13, 14
ACK_NO_SPACE, ACK_OPERATION_CANCELLED = 4, 15
RETRY_S, ABANDON_S = 1.0, 8.0


@dataclass(frozen=True, slots=True)
class Item:
    """One stored item with integer lat/lon (×1e7) as MISSION_ITEM_INT carries them."""

    frame: int
    command: int
    autocontinue: int
    p1: float
    p2: float
    p3: float
    p4: float
    x: int
    y: int
    z: float


@dataclass(slots=True)
class Upload:
    channel: object
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[Item]
    last_s: float
    next_retry_s: float


Send = Callable[[object, mavlink.MAVLink_message], None]


def item_from_msg(m: mavlink.MAVLink_message) -> Item:
    """A MISSION_ITEM (float degrees) or MISSION_ITEM_INT as a stored item."""
    if m.get_type() == "MISSION_ITEM_INT":
        x, y = int(m.x), int(m.y)
    else:
        global_frame = m.frame in (0, 3, 10)
        x = int(round(m.x * 1e7)) if global_frame else int(round(m.x * 1e4))
        y = int(round(m.y * 1e7)) if global_frame else int(round(m.y * 1e4))
    return Item(int(m.frame), int(m.command), int(m.autocontinue), float(m.param1), float(m.param2),
                float(m.param3), float(m.param4), x, y, float(m.z))


class MissionProtocol:
    """Stored items per mission type and the transfer state machine. ``home_item`` gives item 0;
    ``on_mission_changed`` receives the new mission list; ``on_guided_goto`` a current=2 item."""

    def __init__(
        self,
        send: Send,
        home_item: Callable[[], Item],
        on_mission_changed: Callable[[list[Item]], None],
        on_guided_goto: Callable[[Item], bool],
    ) -> None:
        self.send = send
        self.home_item = home_item
        self.on_mission_changed = on_mission_changed
        self.on_guided_goto = on_guided_goto
        self.items: dict[int, list[Item]] = {MISSION: [], FENCE: [], RALLY: []}  # mission: seq 1..
        self.upload: Upload | None = None

    def all_items(self, mission_type: int) -> list[Item]:
        if mission_type == MISSION:
            return [self.home_item(), *self.items[MISSION]]
        return list(self.items.get(mission_type, []))

    def count(self, mission_type: int = MISSION) -> int:
        return len(self.all_items(mission_type))

    # ------------------------------------------------------------------ dispatch
    def handle(self, ch: object, m: mavlink.MAVLink_message, now_s: float) -> bool:
        """Handle a mission-protocol message; False if ``m`` is not one."""
        t = m.get_type()
        mt = int(getattr(m, "mission_type", 0))
        src = (m.get_srcSystem(), m.get_srcComponent())
        if t == "MISSION_REQUEST_LIST":
            self.send(ch, mavlink.MAVLink_mission_count_message(src[0], src[1], self.count(mt), mt))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(ch, src, mt, int(m.seq), as_int=t == "MISSION_REQUEST_INT")
        elif t == "MISSION_COUNT":
            self._start_upload(ch, src, mt, int(m.count), now_s)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            try:
                item_from_msg(m)
            except (ValueError, OverflowError):  # NaN or infinite coordinates
                self._ack(ch, src, mt, ACK_ERROR)
                return True
            if int(m.current) == 2 and mt == MISSION:
                ok = self.on_guided_goto(item_from_msg(m))
                self._ack(ch, src, mt, ACK_ACCEPTED if ok else ACK_ERROR)
            elif int(m.current) == 3 and mt == MISSION:
                self._ack(ch, src, mt, ACK_ACCEPTED)  # altitude change: nothing to do on the water
            else:
                self._upload_item(ch, src, m, now_s)
        elif t == "MISSION_CLEAR_ALL":
            self.items[mt] = []
            if mt == MISSION:
                self.on_mission_changed([])
            self._ack(ch, src, mt, ACK_ACCEPTED)
        elif t == "MISSION_ACK":
            pass  # end of a download; nothing to release
        else:
            return False
        return True

    def _ack(self, ch: object, src: tuple[int, int], mt: int, result: int) -> None:
        self.send(ch, mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mt))

    def _send_item(self, ch: object, src: tuple[int, int], mt: int, seq: int, as_int: bool) -> None:
        items = self.all_items(mt)
        if not 0 <= seq < len(items):
            self._ack(ch, src, mt, ACK_INVALID_SEQUENCE)
            return
        it = items[seq]
        if as_int:
            msg = mavlink.MAVLink_mission_item_int_message(
                src[0], src[1], seq, it.frame, it.command, 0, it.autocontinue, it.p1, it.p2, it.p3, it.p4,
                it.x, it.y, it.z, mt,
            )
        else:
            scale = 1e-7 if it.frame in (0, 3, 10, *GLOBAL_FRAMES_INT) else 1e-4
            frame = {5: 0, 6: 3, 11: 10}.get(it.frame, it.frame)
            msg = mavlink.MAVLink_mission_item_message(
                src[0], src[1], seq, frame, it.command, 0, it.autocontinue, it.p1, it.p2, it.p3, it.p4,
                it.x * scale, it.y * scale, it.z, mt,
            )
        self.send(ch, msg)

    # ------------------------------------------------------------------ upload
    def _start_upload(self, ch: object, src: tuple[int, int], mt: int, count: int, now_s: float) -> None:
        if mt not in self.items:
            self._ack(ch, src, mt, ACK_ERROR)
            return
        if count > 700:
            self._ack(ch, src, mt, ACK_NO_SPACE)
            return
        if count == 0:  # an empty upload clears
            self.items[mt] = []
            if mt == MISSION:
                self.on_mission_changed([])
            self._ack(ch, src, mt, ACK_ACCEPTED)
            return
        self.upload = Upload(ch, src[0], src[1], mt, count, [], now_s, now_s + RETRY_S)
        self._request(self.upload, 0)

    def _request(self, up: Upload, seq: int) -> None:
        self.send(up.channel, mavlink.MAVLink_mission_request_message(up.sysid, up.compid, seq, up.mission_type))

    def _upload_item(self, ch: object, src: tuple[int, int], m: mavlink.MAVLink_message, now_s: float) -> None:
        up = self.upload
        mt = int(getattr(m, "mission_type", 0))
        if up is None or up.channel is not ch or mt != up.mission_type:
            self._ack(ch, src, mt, ACK_DENIED if up is None else ACK_ERROR)
            return
        seq = int(m.seq)
        if seq != len(up.items):
            if seq < len(up.items):
                return  # a duplicate of an item we already have
            self._request(up, len(up.items))
            return
        up.items.append(item_from_msg(m))
        up.last_s = now_s
        up.next_retry_s = now_s + RETRY_S
        if len(up.items) < up.count:
            self._request(up, len(up.items))
            return
        items = up.items[1:] if mt == MISSION else up.items  # seq 0 of a mission is home
        self.items[mt] = items
        self.upload = None
        if mt == MISSION:
            self.on_mission_changed(items)
        self._ack(ch, src, mt, ACK_ACCEPTED)

    def tick(self, now_s: float) -> None:
        """Re-request a missing item after 1 s; abandon an upload after 8 s of silence."""
        up = self.upload
        if up is None:
            return
        if now_s - up.last_s > ABANDON_S:
            self._ack(up.channel, (up.sysid, up.compid), up.mission_type, ACK_OPERATION_CANCELLED)
            self.upload = None
        elif now_s >= up.next_retry_s:
            up.next_retry_s = now_s + RETRY_S
            self._request(up, len(up.items))
