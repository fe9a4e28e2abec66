"""Byte transports shared by the controller's links, the SITL and the proxy.

:mod:`.url` is the one connection-string grammar (mavutil's schemes plus ``inproc:NAME``);
:mod:`.sockets` has a non-blocking byte endpoint class per socket transport (udpin/udp, udpout,
tcpin, tcp) and :func:`~.sockets.open_endpoint`; :mod:`.serialport` the serial port;
:mod:`.pipe` the in-process transport (a server and its client in one process, no sockets).
:class:`tvpomdp_hil.mav.link.Link` parses and taps on top of them, :mod:`sitl.links` keeps its
channels and stream tables on top of them, and the proxy passes their bytes through unchanged.
"""

from tvpomdp_hil.transport.url import NETWORK_SCHEMES, LinkAddress, parse_url, split_host_port

__all__ = ["NETWORK_SCHEMES", "LinkAddress", "parse_url", "split_host_port"]
