"""The connection-string grammar every part of the project accepts (mavutil's, plus ``inproc:``).

``udpin:H:P``, ``udpout:H:P``, ``udp:H:P``, ``tcp:H:P``, ``tcpin:H:P``, a serial device
(``/dev/ttyUSB0,57600``, ``COM3``) and ``inproc:NAME``, an in-memory byte pipe to a server in the
same process (:mod:`tvpomdp_hil.transport.pipe`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from tvpomdp_hil.errors import LinkError

Kind = Literal["udpin", "udpout", "udp", "tcpin", "tcp", "serial", "inproc"]

_HOST_PORT = re.compile(r"^(?P<host>[^:\s]*):(?P<port>\d{1,5})$")
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
NETWORK_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcp")


@dataclass(frozen=True, slots=True)
class LinkAddress:
    """A validated connection string: ``device`` is ``HOST:PORT``, a serial path or a pipe name."""

    url: str
    kind: Kind
    device: str
    baud: int | None = None


def parse_url(url: str, *, baud: int | None = None) -> LinkAddress:
    """Validate a connection string; raise :class:`LinkError` naming it if bad."""
    if not isinstance(url, str) or not url.strip():
        raise LinkError(f"MAVLink URL {url!r}: empty; expected e.g. udpin:0.0.0.0:14550 or /dev/ttyUSB0,57600")
    url = url.strip()
    scheme, sep, rest = url.partition(":")
    if sep and scheme == "inproc":
        if not _NAME.match(rest):
            raise LinkError(f"MAVLink URL {url!r}: expected inproc:NAME (letters, digits, '_', '-', '.')")
        return LinkAddress(url, "inproc", rest)
    if sep and scheme in NETWORK_SCHEMES:
        m = _HOST_PORT.match(rest)
        if not m:
            raise LinkError(f"MAVLink URL {url!r}: expected {scheme}:HOST:PORT")
        port = int(m["port"])
        min_port = 0 if scheme in ("udpin", "udp", "tcpin") else 1
        if not min_port <= port <= 65535:
            raise LinkError(f"MAVLink URL {url!r}: port {port} out of range {min_port}..65535")
        host = m["host"] or ("0.0.0.0" if scheme in ("udpin", "udp", "tcpin") else "")
        if not host:
            raise LinkError(f"MAVLink URL {url!r}: missing host")
        return LinkAddress(url, scheme, f"{host}:{port}")  # type: ignore[arg-type]
    if url.startswith("/") or re.match(r"^COM\d+", url, re.IGNORECASE):
        device, _, baud_text = url.partition(",")
        if baud_text:
            if not baud_text.isdigit() or int(baud_text) <= 0:
                raise LinkError(f"MAVLink URL {url!r}: baud {baud_text!r} is not a positive integer")
            if baud is not None and baud != int(baud_text):
                raise LinkError(f"MAVLink URL {url!r}: baud in URL ({baud_text}) disagrees with baud={baud}")
            baud = int(baud_text)
        if baud is not None and baud <= 0:
            raise LinkError(f"MAVLink URL {url!r}: baud {baud} is not positive")
        return LinkAddress(url, "serial", device, baud or 57600)
    raise LinkError(
        f"MAVLink URL {url!r}: unknown form; use udpin:H:P, udpout:H:P, udp:H:P, tcp:H:P, tcpin:H:P, "
        "inproc:NAME or a serial device such as /dev/ttyUSB0,57600"
    )


def split_host_port(device: str) -> tuple[str, int]:
    host, _, port = device.rpartition(":")
    return host, int(port)
