"""The shared byte transports on real loopback sockets: URL open, peers, clients, buffering, reconnects."""

from __future__ import annotations

import socket
import time

import pytest

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.transport import sockets
from tvpomdp_hil.transport.sockets import Stream, TcpClient, TcpServer, UdpClient, UdpServer, open_endpoint


def _read_until(ep: sockets.ByteEndpoint, n_bytes: int, timeout_s: float = 5.0) -> bytes:
    got = b""
    end = time.monotonic() + timeout_s
    while len(got) < n_bytes and time.monotonic() < end:
        ep.service(time.monotonic())
        for fd in ep.fds():
            for chunk in ep.read(fd):
                got += chunk.data
        time.sleep(0.005)
    return got


def test_open_endpoint_picks_the_class_by_scheme_and_names_bad_urls() -> None:
    kinds = {"udpin:127.0.0.1:0": UdpServer, "udp:127.0.0.1:0": UdpServer, "udpout:127.0.0.1:9": UdpClient,
             "tcpin:127.0.0.1:0": TcpServer}
    for url, cls in kinds.items():
        ep = open_endpoint(url)
        try:
            assert type(ep) is cls
            assert ep.bound.split(":")[0] in ("udpin", "udpout", "tcpin")
        finally:
            ep.close()
    with pytest.raises(LinkError, match="not a socket URL"):
        open_endpoint("/dev/ttyUSB0,57600")
    with pytest.raises(LinkError, match="tcp:127.0.0.1:1: cannot connect"):
        open_endpoint("tcp:127.0.0.1:1", reconnect_s=None)  # nobody listens on port 1: named, not hung
    ep = open_endpoint("udpin::0", empty_host="127.0.0.1")
    try:
        assert ep.address[0] == "127.0.0.1"
    finally:
        ep.close()


def test_udp_server_answers_its_most_recent_peers() -> None:
    server = UdpServer("udpin:127.0.0.1:0", "127.0.0.1", 0, max_peers=2)
    clients = [UdpClient("udpout", "127.0.0.1", server.address[1]) for _ in range(3)]
    try:
        assert not server.write(b"nobody yet")
        for i, c in enumerate(clients):
            assert c.write(b"hi%d" % i)
            assert _read_until(server, 3) == b"hi%d" % i
        assert server.peers == [clients[1].local_address, clients[2].local_address]
        server.write(b"back")
        assert _read_until(clients[2], 4) == b"back" and _read_until(clients[1], 4) == b"back"
        assert _read_until(clients[0], 4, timeout_s=0.3) == b""  # pushed out of the two-peer list
    finally:
        for ep in (server, *clients):
            ep.close()


def test_tcp_server_one_client_at_a_time_newer_replaces_older() -> None:
    server = TcpServer("tcpin:127.0.0.1:0", "127.0.0.1", 0, max_clients=1)
    first = TcpClient("tcp", "127.0.0.1", server.address[1], reconnect_s=None)
    try:
        assert first.write(b"one")
        assert _read_until(server, 3) == b"one" and server.epoch == 1 and not server.eof
        second = TcpClient("tcp", "127.0.0.1", server.address[1], reconnect_s=None)
        second.write(b"two")
        assert _read_until(server, 3) == b"two" and len(server.streams) == 1
        assert server.epoch == 3  # the older connection ended, the newer began
        assert _read_until(first, 1, timeout_s=2.0) == b"" and first.eof  # the replaced client sees EOF
        second.close()
        deadline = time.monotonic() + 3
        while not server.eof and time.monotonic() < deadline:
            _read_until(server, 1, timeout_s=0.05)
        assert server.eof  # its client left, none connected: the server still listens
    finally:
        first.close()
        server.close()


def test_tcp_client_reconnects_while_its_server_is_away() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    client = TcpClient("tcp", "127.0.0.1", port, reconnect_s=0.05)  # no server yet: not an error
    try:
        assert not client.streams and not client.eof and not client.write(b"lost")
        server = TcpServer("tcpin", "127.0.0.1", port)
        try:
            deadline = time.monotonic() + 5
            while not client.streams and time.monotonic() < deadline:
                client.service(time.monotonic())
                time.sleep(0.02)
            assert client.write(b"late")
            assert _read_until(server, 4) == b"late"
        finally:
            server.close()
    finally:
        client.close()


def test_a_stream_whose_peer_does_not_read_buffers_then_drops(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sockets, "MAX_TX_BUFFER", 1 << 20)
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    sender = socket.create_connection(listener.getsockname())
    receiver, _ = listener.accept()
    s = Stream(sender, None)
    try:
        block = b"x" * 65536
        sent = 0
        while s.send(block):  # never blocks: what the kernel does not take waits in the stream
            sent += 1
            assert sent < 200, "a 1 MiB buffer must fill"
        assert s.tx_dropped == 1 and len(s.txbuf) > 0 and s.alive
        total = sent * len(block)
        receiver.settimeout(5.0)
        got = 0
        while got < total:  # every byte that was accepted arrives, in order, once the peer reads
            got += len(receiver.recv(1 << 20))
            s.flush()
        assert got == total and not s.txbuf
    finally:
        s.close()
        receiver.close()
        listener.close()
