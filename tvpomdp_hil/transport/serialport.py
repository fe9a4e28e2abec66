"""A serial port as a byte endpoint (pyserial), e.g. a telemetry radio or the autopilot's USB port.

Non-blocking reads of what is waiting; with ``autoreconnect`` a port that fails (USB unplugged) is
reopened on the next read, otherwise it stays closed and :attr:`SerialPort.eof` is set.
"""

from __future__ import annotations

from typing import Any

from tvpomdp_hil.transport.sockets import ByteEndpoint, Chunk


class SerialPort(ByteEndpoint):
    def __init__(self, url: str, device: str, baud: int, *, autoreconnect: bool = False) -> None:
        import serial  # pyserial: only where a serial link is opened

        self.url = url
        self.kind = "serial"
        self.device, self.baud = device, baud
        self.autoreconnect = autoreconnect
        self._serial = serial
        self.port: Any = serial.Serial(device, baud, timeout=0, write_timeout=1.0)
        self._ended = False

    @property
    def address(self) -> tuple[str, int]:
        return (self.device, self.baud)

    @property
    def bound(self) -> str:
        return self.url

    @property
    def eof(self) -> bool:
        return self._ended

    def fds(self) -> list[int]:
        return [] if self.port is None else [self.port.fileno()]

    def _failed(self) -> None:
        try:
            if self.port is not None:
                self.port.close()
        except (OSError, self._serial.SerialException):
            pass
        self.port = None
        if not self.autoreconnect:
            self._ended = True

    def _reopen(self) -> bool:
        try:
            self.port = self._serial.Serial(self.device, self.baud, timeout=0, write_timeout=1.0)
        except (OSError, self._serial.SerialException):
            return False
        return True

    def read(self, fd: int = -1) -> list[Chunk]:
        if self.port is None and not (self.autoreconnect and self._reopen()):
            return []
        try:
            data = self.port.read(max(1, self.port.in_waiting))
        except (OSError, self._serial.SerialException):
            self._failed()
            return []
        return [Chunk(bytes(data), False, None)] if data else []

    def write(self, data: bytes, to: Any = None) -> bool:
        if self.port is None:
            return False
        try:
            self.port.write(data)
        except (OSError, self._serial.SerialException):
            self._failed()
            return False
        return True

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (OSError, self._serial.SerialException):
                pass
        self.port = None
