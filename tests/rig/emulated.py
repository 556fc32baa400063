"""The GRBL emulator (`sim.grbl`) as an in-memory transport for the driver, in real time.

`EmulatedGrbl` steps a `GrblEmulator` on a thread (1 ms steps locked to the wall clock) and
offers the transport interface `rig.grbl.Grbl` uses (`read`, `write`, `close`). Bytes reach the
controller at the UART's rate (115200 baud), so the receive buffer fills as on the board. The
link can be made noisy: `corrupt_status` garbles the next N status reports, `drop_ok` loses the
next N `ok` lines. Every byte the host wrote is logged with its time (`written`).
"""

from __future__ import annotations

import threading
import time

from sim.grbl import PROJECT_SETTINGS, EmulatorConfig, GrblEmulator


class EmulatedGrbl:
    def __init__(self, config: EmulatorConfig | None = None, *, baud: int = 115200, **kw) -> None:
        if config is None:
            kw.setdefault("settings", dict(PROJECT_SETTINGS))
            kw.setdefault("start_mm", (50.0, 50.0))
            config = EmulatorConfig(**kw)
        self.g = GrblEmulator(config)
        self.g.read()  # the power-up banner went out before anyone listened
        self.g.power_on()  # the DTR pulse of the port open
        self._bytes_per_s = baud / 10.0
        self._lock = threading.Lock()
        self._out = bytearray()
        self._tx_line = bytearray()
        self._in = bytearray()
        self._budget = 0.0
        self.written: list[tuple[float, bytes]] = []
        self.corrupt_status = 0
        self.drop_ok = 0
        self.closed = False
        self._thread = threading.Thread(target=self._run, name="emulated-grbl", daemon=True)
        self._thread.start()

    # -- the transport -------------------------------------------------------------------
    def read(self, n: int) -> bytes:
        deadline = time.monotonic() + 0.02
        while time.monotonic() < deadline and not self.closed:
            with self._lock:
                if self._out:
                    data = bytes(self._out[:n])
                    del self._out[:n]
                    return data
            time.sleep(0.001)
        return b""

    def write(self, data: bytes) -> int:
        with self._lock:
            self.written.append((time.monotonic(), bytes(data)))
            self._in += data
        return len(data)

    def close(self) -> None:
        """The driver closed the port; the controller runs on (stop() ends it)."""

    # -- for tests -----------------------------------------------------------------------
    def realtime_bytes(self) -> bytes:
        with self._lock:
            return b"".join(b for _, b in self.written if len(b) == 1 and (b[0] >= 0x80 or b in b"!~\x18"))

    def jog_lines(self) -> list[str]:
        with self._lock:
            text = b"".join(b for _, b in self.written).decode("latin-1")
        return [line for line in text.split("\n") if line.startswith("$J=")]

    def do(self, fn):  # run fn(emulator) between two steps
        with self._lock:
            return fn(self.g)

    def stop(self) -> None:
        self.closed = True
        self._thread.join(timeout=2.0)

    # -- the device loop -----------------------------------------------------------------
    def _emit(self, data: bytes) -> None:
        self._tx_line += data
        while b"\n" in self._tx_line:
            i = self._tx_line.index(b"\n")
            line = bytes(self._tx_line[: i + 1])
            del self._tx_line[: i + 1]
            if line.startswith(b"<") and self.corrupt_status > 0:
                self.corrupt_status -= 1
                line = line[:7] + b"\xff#" + line[9:]
            elif line == b"ok\r\n" and self.drop_ok > 0:
                self.drop_ok -= 1
                continue
            self._out += line

    def _run(self) -> None:
        dt = 0.001
        t_next = time.monotonic()
        while not self.closed:
            now = time.monotonic()
            if now < t_next:
                time.sleep(t_next - now)
                continue
            steps = min(50, int((now - t_next) / dt) + 1)
            with self._lock:
                for _ in range(steps):
                    if self._in:
                        self._budget += self._bytes_per_s * dt
                        k = int(self._budget)
                        if k:
                            self._budget -= k
                            chunk = bytes(self._in[:k])
                            del self._in[:k]
                            self.g.receive(chunk)
                    else:
                        self._budget = 0.0
                    self.g.step(dt)
                self._emit(self.g.read())
            t_next += steps * dt
            if t_next < now - 0.1:
                t_next = now  # fell far behind (a loaded machine): do not run in bursts
