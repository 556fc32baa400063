"""Byte transports for the drivers: a pyserial port, or anything with the same read/write.

A transport has `read(n) -> bytes` (returns what arrived within its timeout, possibly b""),
`write(data) -> int | None` and `close()`. `SerialTransport` wraps pyserial (device paths such as
`/dev/ttyACM0`, pseudo-terminals, and pyserial URLs like `socket://host:port`) and turns every way a
vanished port shows itself into one exception, `TransportClosed`, so that the device classes report
a disconnect instead of hanging on it.
"""

from __future__ import annotations

import threading
from typing import Any, Protocol, runtime_checkable


class TransportClosed(ConnectionError):
    """The port is gone (unplugged, closed by the other end, or closed here)."""


class TransportError(OSError):
    """The port could not be opened or configured (names the port)."""


@runtime_checkable
class Transport(Protocol):
    def read(self, n: int) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def close(self) -> None: ...


class SerialTransport:
    """A pyserial port with a short read timeout, raising TransportClosed on disconnect.

    Opening a USB serial port toggles DTR, which resets an Arduino running GRBL (the driver
    then waits for the banner). `dtr_reset=False` keeps DTR low on open where the platform
    allows it (no reset; the driver then soft-resets instead).
    """

    def __init__(
        self,
        port: str,
        baudrate: int = 115200,
        *,
        read_timeout_s: float = 0.02,
        write_timeout_s: float = 1.0,
        dtr_reset: bool = True,
    ) -> None:
        try:
            import serial
        except ImportError as exc:  # pragma: no cover - pyserial is a core dependency
            raise TransportError("pyserial is not installed: pip install pyserial") from exc
        self._serial_mod = serial
        self.port = port
        try:
            ser = serial.serial_for_url(
                port,
                baudrate=baudrate,
                timeout=read_timeout_s,
                write_timeout=write_timeout_s,
                do_not_open=True,
            )
            if not dtr_reset:
                ser.dtr = False
            ser.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"cannot open serial port {port!r}: {exc}") from exc
        self._ser: Any = ser
        self._write_lock = threading.Lock()
        self._closed = False

    def read(self, n: int) -> bytes:
        if self._closed:
            raise TransportClosed(f"{self.port}: closed")
        try:
            waiting = self._ser.in_waiting
            data = self._ser.read(max(1, min(n, waiting)) if waiting else 1)
            if waiting and len(data) < n:
                more = self._ser.in_waiting
                if more:
                    data += self._ser.read(min(more, n - len(data)))
            return bytes(data)
        except Exception as exc:
            # pyserial reports a vanished device as "readiness to read but returned no data";
            # a pty whose master closed gives EIO (OSError, or termios.error from tcdrain);
            # TypeError/AttributeError: closed under us. Any failure of the port means it is gone.
            raise TransportClosed(f"{self.port}: {exc}") from exc

    def write(self, data: bytes) -> int | None:
        if self._closed:
            raise TransportClosed(f"{self.port}: closed")
        with self._write_lock:
            try:
                n = self._ser.write(data)
                self._ser.flush()
                return n
            except self._serial_mod.SerialTimeoutException as exc:
                raise TransportClosed(f"{self.port}: write timed out ({exc})") from exc
            except Exception as exc:  # see read(): termios.error is not an OSError
                raise TransportClosed(f"{self.port}: {exc}") from exc

    def reset_input_buffer(self) -> None:
        try:
            self._ser.reset_input_buffer()
        except (self._serial_mod.SerialException, OSError) as exc:
            raise TransportClosed(f"{self.port}: {exc}") from exc

    def close(self) -> None:
        self._closed = True
        try:
            self._ser.close()
        except Exception:  # closing a port that vanished may raise; it is closed either way
            pass


def open_serial(port: str, baudrate: int = 115200, **kwargs: Any) -> SerialTransport:
    """Open `port` (path or pyserial URL) as a SerialTransport."""
    return SerialTransport(port, baudrate, **kwargs)
