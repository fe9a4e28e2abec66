"""The proxy's endpoints: the shared byte transports of :mod:`tvpomdp_hil.transport.sockets`.

Why not :func:`tvpomdp_hil.mav.link.connect`: a :class:`~tvpomdp_hil.mav.link.Link` hands out
*parsed messages* and writes only by re-packing a message with its own sequence number and its own
signature, and it silently drops frames that fail to parse. A proxy must pass the bytes it received
unchanged (re-encoding would break MAVLink 2 signatures and sequence numbers) and must be able to
pass on a frame it cannot decode (unknown id, corrupted on purpose). So it opens the byte endpoints
under the Link directly, with the same URL grammar. Serial ports are not supported by the proxy.

TCP: the proxy keeps one connection per side; a new client of ``tcpin`` replaces the old one,
and ``tcp`` reconnects every 0.2 s while the server is away. An incomplete frame left at the end
of a closed connection is dropped (counted in ``junk_bytes_dropped``), since it can never
complete and would corrupt the first frame of the next connection at the receiver.

A host left empty (``udpin::14550``) binds 127.0.0.1, not every interface; give ``0.0.0.0``
explicitly to listen on all interfaces.
"""

from __future__ import annotations

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.transport import parse_url
from tvpomdp_hil.transport.sockets import RECONNECT_S, ByteEndpoint, Chunk
from tvpomdp_hil.transport.sockets import open_endpoint as _open_socket

Endpoint = ByteEndpoint


def open_endpoint(url: str) -> Endpoint:
    """Open ``udpin:``/``udp:``/``udpout:``/``tcpin:``/``tcp:`` for raw bytes; LinkError names the URL."""
    address = parse_url(url)
    if address.kind == "serial":
        raise LinkError(f"proxy endpoint {url!r}: serial ports are not supported by the proxy (use udp/tcp)")
    if address.kind == "inproc":
        raise LinkError(f"proxy endpoint {url!r}: in-process pipes are not supported by the proxy (use udp/tcp)")
    try:
        return _open_socket(url, empty_host="127.0.0.1", max_peers=1, max_clients=1, reconnect_s=RECONNECT_S)
    except LinkError as exc:
        raise LinkError(f"proxy endpoint {exc}") from exc


__all__ = ["Chunk", "Endpoint", "open_endpoint"]
