"""The GRBL emulator (`sim.grbl`) as a device for the driver, in real time: in memory, or on a
real pseudo-terminal.

`EmulatedGrbl` steps a `GrblEmulator` on a thread (1 ms steps locked to the wall clock). In
memory (the default) it offers the transport interface `rig.grbl.Grbl` uses (`read`, `write`,
`close`); the construction is the port open (a DTR reset: GRBL powers up and forgets its
position). With `pty=True` it plays the board on the device side of a pseudo-terminal
(`sim.serve.PtyEndpoint`, as `hapctl sim serve` does): `port` is the path a driver, a CLI
command or another process opens with pyserial; every open resets the board as the DTR pulse
resets an Arduino (after `boot_s`, during which bytes are lost, the banner comes), and
`disconnect()` makes the port vanish (the host's reads fail). `dtr_reset=False` is a board
whose port open does not reset it (auto-reset disabled): it keeps its state and position.

Bytes reach the controller at the UART's rate (115200 baud), so the receive buffer fills as on
the board. The link can be made noisy: `corrupt_status` garbles the next N status reports,
`drop_ok` loses the next N `ok` lines. Every byte the host wrote is logged with its time
(`written`); `max_queued_blocks` and `max_rx_bytes` are the most planner blocks and receive
buffer bytes the controller held at once.
"""

from __future__ import annotations

import threading
import time

from sim.grbl import PROJECT_SETTINGS, EmulatorConfig, GrblEmulator
from sim.serve import PtyEndpoint

# GRBL's real-time bytes but the status poll `?`: feed hold, resume, reset, 0x80.. (jog cancel, overrides)
REALTIME_BYTES = b"!~\x18" + bytes(range(0x80, 0x100))
_REALTIME_AND_POLL = REALTIME_BYTES + b"?"
_NOT_REALTIME = bytes(b for b in range(256) if b not in REALTIME_BYTES)


class EmulatedGrbl:
    def __init__(self, config: EmulatorConfig | None = None, *, baud: int = 115200, pty: bool = False,
                 boot_s: float = 0.05, dtr_reset: bool = True, **kw) -> None:
        if config is None:
            kw.setdefault("settings", dict(PROJECT_SETTINGS))
            kw.setdefault("start_mm", (50.0, 50.0))
            config = EmulatorConfig(**kw)
        self.g = GrblEmulator(config)
        self.g.read()  # the power-up banner went out before anyone listened
        self.endpoint = PtyEndpoint() if pty else None
        self.port = self.endpoint.path if self.endpoint is not None else "emulator"
        self.dtr_reset = dtr_reset
        if self.endpoint is None and dtr_reset:
            self.g.power_on()  # the DTR pulse of the port open
        self._boot_s = boot_s
        self._boot_until: float | None = None
        self._bytes_per_s = baud / 10.0
        self._lock = threading.Lock()
        self._out = bytearray()
        self._tx_line = bytearray()
        self._in = bytearray()
        self._budget = 0.0
        self.written: list[tuple[float, bytes]] = []
        self.corrupt_status = 0
        self.drop_ok = 0
        self.max_queued_blocks = 0
        self.max_rx_bytes = 0
        self.n_opens = 0
        self.closed = False
        self._thread = threading.Thread(target=self._run, name="emulated-grbl", daemon=True)
        self._thread.start()

    # -- the transport (in memory) ---------------------------------------------------------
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
        """The real-time bytes the host sent (`!`, `~`, 0x18, 0x85 ...), status polls left out."""
        with self._lock:
            chunks = [chunk for _, chunk in self.written]
        return b"".join(chunks).translate(None, _NOT_REALTIME)

    def jog_lines(self) -> list[str]:
        return [line for line in self.lines() if line.startswith("$J=")]

    def lines(self) -> list[str]:
        """Every line the host sent, real-time bytes (status polls too) taken out: a `?` written
        between two lines is no part of either."""
        with self._lock:
            chunks = [chunk for _, chunk in self.written]
        data = b"".join(chunks).translate(None, _REALTIME_AND_POLL)
        return data.decode("latin-1").split("\n")[:-1]

    def do(self, fn):  # run fn(emulator) between two steps
        with self._lock:
            return fn(self.g)

    def at_rest(self) -> bool:
        """Nothing moving and nothing queued: Idle (or Alarm, Hold:0) with an empty planner."""
        with self._lock:
            return self.g.planner.queued == 0 and self.g.planner.speed_mm_s == 0.0 and self.g.state in (
                "Idle", "Alarm", "Hold", "Check")

    def disconnect(self) -> None:
        """Pull the cable (pty only): the port vanishes, the host's reads and writes fail. The
        controller runs on: the machine finishes what it has queued and stops."""
        assert self.endpoint is not None, "disconnect() needs pty=True"
        with self._lock:
            self.endpoint.close()

    def alarm_after_jogs(self, n: int, code: int = 1) -> threading.Thread:
        """Fault injection: ALARM:code as soon as the host has sent its n-th jog line (from a
        thread, for a host that runs in the test's own thread, e.g. a CLI command)."""
        def run() -> None:
            while not self.closed and len(self.jog_lines()) < n:
                time.sleep(0.002)
            if not self.closed:
                self.do(lambda e: e.trigger_alarm(code))

        t = threading.Thread(target=run, name="alarm-after-jogs", daemon=True)
        t.start()
        return t

    def stop(self) -> None:
        self.closed = True
        self._thread.join(timeout=2.0)
        if self.endpoint is not None:
            self.endpoint.close()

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

    def _pty_in(self, now: float) -> None:
        """The device side of the pty: a client's open resets the board (after boot_s)."""
        ep = self.endpoint
        assert ep is not None
        opened, closed = ep.check()
        if opened:
            self.n_opens += 1
            if self.dtr_reset:
                self._boot_until = now + self._boot_s
        if opened or closed:
            self._in.clear()
            self._out.clear()
        data = ep.read()
        if self._boot_until is not None:
            if now < self._boot_until:
                return  # the bootloader eats what arrives while it runs
            self._boot_until = None
            self._tx_line.clear()
            self.g.read()
            self.g.power_on()
        if data:
            self.written.append((now, data))
            self._in += data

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
                if self.endpoint is not None:
                    if not self.endpoint.present:
                        self._in.clear()
                    else:
                        self._pty_in(now)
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
                    self.max_queued_blocks = max(self.max_queued_blocks, self.g.planner.queued)
                    self.max_rx_bytes = max(self.max_rx_bytes, self.g.rx_buffered_bytes)
                self._emit(self.g.read())
                if self.endpoint is not None and self._boot_until is None and self._out:
                    self.endpoint.write(bytes(self._out))
                    self._out.clear()
            t_next += steps * dt
            if t_next < now - 0.1:
                t_next = now  # fell far behind (a loaded machine): do not run in bursts
