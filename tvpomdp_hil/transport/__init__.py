"""Byte transports shared by the controller's links, the SITL and the proxy.

:mod:`.url` is the one connection-string grammar (mavutil's schemes plus ``inproc:NAME``);
:mod:`.pipe` is the in-process transport (a server and its client in one process, no sockets).
"""

from tvpomdp_hil.transport.url import NETWORK_SCHEMES, LinkAddress, parse_url, split_host_port

__all__ = ["NETWORK_SCHEMES", "LinkAddress", "parse_url", "split_host_port"]
