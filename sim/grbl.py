"""A GRBL 1.1 emulator: the line protocol of the firmware over any byte transport.

The host writes bytes with `receive(data)`, the emulator's replies come out of `read()`, and
`step(dt_s)` advances time: the main loop (blocked lines, dwells, homing) and the motion
(`sim.motion.LookAhead`). `sim.serve` puts it on a pseudo-terminal; tests drive it directly.

What it does as GRBL 1.1h does (documents: "Grbl v1.1 Interface", "Commands", "Jogging"):

- Replies `ok\\r\\n` / `error:N\\r\\n`, `ALARM:N`, `[MSG:...]`, the banner
  `\\r\\nGrbl 1.1h ['$' for help]\\r\\n` on power-up and soft reset.
- A 128-byte serial receive buffer: real-time bytes (`?` `!` `~` 0x18 and every byte >= 0x80,
  e.g. 0x85 jog cancel and the overrides 0x90..0x97) are picked off and never stored; other bytes
  beyond the free space are lost, as on the board. The main loop empties the buffer into an
  80-character line buffer whenever it is not blocked; it blocks while a motion line waits for a
  free planner block (15 blocks), during a dwell, homing, an EEPROM write or a critical alarm.
  Whitespace and control characters are dropped, comments `(...)` and `;...` removed, letters
  upper-cased; both `\\r` and `\\n` end a line (so `\\r\\n` gives two `ok`s, as on GRBL).
- `?` status `<State|MPos:x,y,z|Bf:blocks,bytes|FS:feed,speed|Pn:pins>` (WPos when $10 bit 0 is
  clear, Bf when $10 bit 1 is set: stock $10=1 has none; Pn: when `set_pins` has triggered
  limit or control pins), with `|WCO:` in the first report after a reset and
  every 10 (idle) or 30 (busy) reports, and `|Ov:` the report after a WCO and every 10 / 20.
  States Idle, Run, Hold:0, Hold:1, Jog, Alarm, Check, Home, Sleep. Positions are on the step
  grid ($100, $101 steps/mm; 0.025 mm at the X-Carve's 40): every motion target is rounded to
  whole steps (`lround`, planner.c plan_buffer_line; a target within half a step of where the
  machine will be is an empty block: ok, no motion), and the report gives the step counters over
  steps/mm (report.c report_realtime_status). G91 increments start from the unrounded target,
  as GRBL's parser keeps it, until the parser resynchronises with the steps.
- `$$` prints $0..$132 as GRBL 1.1 does; `$x=val` stores a setting (error:3 for unknown
  numbers, error:4 for negative values, error:10 for $20=1 without homing, error:8 unless idle
  or in alarm); $110/$111 (mm/min), $120/$121 (mm/s^2) and $11 set the planner's limits.
  Settings writes take `eeprom_write_s`, during which received bytes are lost (the reason
  settings must be sent one at a time, waiting for the `ok`).
- `$J=` jogs with G20/G21, G90/G91, G53, X Y Z, F (required, and not 0 with axis words:
  error:22), N; anything else is error:16 (command words, G28/G30/G92/G4 included) or error:36
  (value words); soft limits turn a target outside the travel into error:15 without motion,
  comparing float32 targets with float32 bounds as the AVR does (99.8 + 0.3 > 100.1). Jogs are
  accepted in Idle or Jog only (error:8).
- G-code: G0 G1 G4 G10 L2/L20 G17 G20 G21 G53 G54..G59 G90 G91 G94, M0 M1 M2 M3 M4 M5 M8 M9 M30,
  F L N P S T X Y Z, with GRBL's error codes for the common mistakes (1, 2, 20, 21, 22, 23, 25,
  26, 27, 28, 29, 36, 9 in alarm or while jogging). A G0/G1 target outside the soft limits
  raises ALARM:2 and waits for a reset (a critical alarm, as GRBL does). Arcs, probing,
  G28/G30/G92 are error:20.
- `!` feed hold (decelerate, Hold:1 -> Hold:0; in Idle at once Hold:0; during a jog it cancels
  the jog and the state stays Jog), `~` resume, 0x85 jog cancel in the Jog state only
  (decelerate within the limits, flush the queued jogs, back to Idle; a second one during the
  cancel does nothing). Real-time requests are executed before each line: in Hold:0 and during a
  jog cancel no line is parsed (GRBL's suspend loop) until `~`, the cancel's end or a reset, and
  lines still buffered then run (jogs after a cancel start moving). 0x18 soft
  reset (ALARM:3 if it interrupts motion), `$X` unlock, `$H` homing, `$C` check mode (leaving
  it resets), `$G`, `$#`, `$I`, `$N`, `$SLP`, `$RST=`, `$` help.
- Settings: the stock X-Carve ones (`default_settings`, GRBL's DEFAULTS_X_CARVE_500MM) unless
  `EmulatorConfig.settings` overrides them; `PROJECT_SETTINGS` is the project's set-up (docs/rig.md).
- Power-up (construction, `power_on()`: the DTR reset of a port open) clears the machine
  position as GRBL's main() does, while the carriage stays where it is (`position_mm` is the
  physical carriage, `machine_position_mm` what GRBL believes); `$H` seeks the physical
  switches and sets the position. `homed_at_start=True` starts as if powered up and homed at
  `start_mm` (a test set-up).

Coordinates. The machine is set up as a homed X-Carve would be for the token:

- `machine_origin="workspace"` (the default): GRBL built with HOMING_FORCE_SET_ORIGIN (`Z` in
  `$I`'s options), homing towards -X -Y ($23=3), so machine positions live in
  [0, $130] x [0, $131] with the machine zero at the workspace's lower-left corner (x0, y0) of
  the scene, $130/$131 = the workspace's size. The G54 work offset is preset to (-x0, -y0, 0):
  the work zero is the token's lower-left corner, so WPos = MPos - WCO is the scene frame (the
  status reports MPos and, every few reports, `WCO:-x0,-y0,0`). G10 L2/L20 change the offsets
  as on GRBL.
- `machine_origin="scene"`: MPos is the scene frame itself (G54 zero, WCO:0,0,0) and the soft
  limits are the box [x0, x0 + $130] x [y0, y0 + $131] in it: not a box a real GRBL can have
  unless x0 = y0 = 0 (its box always has a corner at machine zero), so `$I` reports no `Z`.
- Z has no travel ($132 = 0): the simulated carriage is XY only and reports z = 0.

Deviations: the position survives soft resets (GRBL keeps it too, but a real machine halted
mid-move may lose steps). With homing enabled ($22=1) power-up starts in Alarm with
`[MSG:'$H'|'$X' to unlock]` (HOMING_INIT_LOCK) unless `homing_lock=False` (then `$I` shows `L`).
Regular G28/G30/G92 are error:20 (not emulated). `$H` is a seek to the switches at $25
followed by the locate phase's duration (2 x $27 at $24) without further motion. Overrides are
tracked and reported; feed and rapid overrides change the planner's speeds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from sim.motion import LookAhead, MotionLimits

VERSION = "1.1h"
BUILD_DATE = "20190830"
BANNER = f"\r\nGrbl {VERSION} ['$' for help]\r\n".encode()
RX_BUFFER_BYTES = 128
LINE_BUFFER_CHARS = 80
MM_PER_INCH = 25.4

# Status (error) codes of GRBL 1.1.
ERR_EXPECTED_COMMAND_LETTER = 1
ERR_BAD_NUMBER_FORMAT = 2
ERR_INVALID_STATEMENT = 3
ERR_NEGATIVE_VALUE = 4
ERR_SETTING_DISABLED = 5
ERR_SETTING_STEP_PULSE_MIN = 6
ERR_IDLE_ERROR = 8
ERR_SYSTEM_GC_LOCK = 9
ERR_SOFT_LIMIT_ERROR = 10
ERR_OVERFLOW = 11
ERR_TRAVEL_EXCEEDED = 15
ERR_INVALID_JOG_COMMAND = 16
ERR_UNSUPPORTED_COMMAND = 20
ERR_MODAL_GROUP_VIOLATION = 21
ERR_UNDEFINED_FEED_RATE = 22
ERR_COMMAND_VALUE_NOT_INTEGER = 23
ERR_WORD_REPEATED = 25
ERR_NO_AXIS_WORDS = 26
ERR_INVALID_LINE_NUMBER = 27
ERR_VALUE_WORD_MISSING = 28
ERR_UNSUPPORTED_COORD_SYS = 29
ERR_G53_INVALID_MOTION_MODE = 30
ERR_UNUSED_WORDS = 36

# Alarm codes.
ALARM_HARD_LIMIT = 1
ALARM_SOFT_LIMIT = 2
ALARM_ABORT_CYCLE = 3
ALARM_HOMING_FAIL_RESET = 6
CRITICAL_ALARMS = (ALARM_HARD_LIMIT, ALARM_SOFT_LIMIT)

CMD_RESET = 0x18
CMD_STATUS = ord("?")
CMD_HOLD = ord("!")
CMD_RESUME = ord("~")
CMD_SAFETY_DOOR = 0x84
CMD_JOG_CANCEL = 0x85

# Settings in the order `$$` prints them; True marks integer-valued ones.
_SETTING_IS_INT = {
    0: True, 1: True, 2: True, 3: True, 4: True, 5: True, 6: True, 10: True, 11: False,
    12: False, 13: True, 20: True, 21: True, 22: True, 23: True, 24: False, 25: False, 26: True,
    27: False, 30: True, 31: True, 32: True, 100: False, 101: False, 102: False, 110: False,
    111: False, 112: False, 120: False, 121: False, 122: False, 130: False, 131: False,
    132: False,
}
_BOOL_SETTINGS = (4, 5, 6, 13, 20, 21, 22, 32)


def default_settings(travel_mm: tuple[float, float] = (145.0, 145.0)) -> dict[int, float]:
    """GRBL 1.1h's stock settings for an X-Carve (`DEFAULTS_X_CARVE_500MM` in defaults.h):
    MPos without buffer state ($10=1), $11=0.020, soft and hard limits and homing off
    ($20=$21=$22=0), 8000 mm/min, 500 mm/s^2; the X/Y travel is the emulated workspace's."""
    return {
        0: 10, 1: 255, 2: 0, 3: 3, 4: 0, 5: 0, 6: 0,
        10: 1,  # MPos, no Bf:
        11: 0.020, 12: 0.002, 13: 0,
        20: 0, 21: 0, 22: 0, 23: 3,
        24: 25.0, 25: 750.0, 26: 250, 27: 1.0,
        30: 10000, 31: 0, 32: 0,
        100: 40.0, 101: 40.0, 102: 188.947,
        110: 8000.0, 111: 8000.0, 112: 500.0,
        120: 500.0, 121: 500.0, 122: 50.0,
        130: float(travel_mm[0]), 131: float(travel_mm[1]), 132: 100.0,
    }


# The project's X-Carve as docs/rig.md sets it up (homing and soft limits on, buffer state in
# status reports, 120 mm/s): the settings the virtual rig and many tests override the stock ones with.
PROJECT_SETTINGS: dict[int, float] = {10: 3, 20: 1, 22: 1, 110: 7200.0, 111: 7200.0}  # $11: stock 0.020


class EmulatorConfigError(ValueError):
    """Invalid emulator configuration (workspace, start position, settings)."""


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated controller is set up (not the `$` settings a host can change)."""

    workspace_mm: tuple[float, float, float, float] = (0.0, 0.0, 145.0, 145.0)  # x0, y0, x1, y1, scene
    start_mm: tuple[float, float] | None = None  # power-up position (scene); None: the workspace centre
    machine_origin: str = "workspace"  # "workspace": machine zero at its corner; "scene": MPos = scene
    homing_lock: bool = True  # power up in Alarm when $22=1 (GRBL's HOMING_INIT_LOCK)
    homed_at_start: bool = False  # test set-up: start as if powered up and homed ($H) at start_mm
    eeprom_write_s: float = 0.02  # a settings write blocks the board (and loses bytes) this long
    settings: dict[int, float] = field(default_factory=dict)  # overrides of the defaults

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.workspace_mm
        if not all(math.isfinite(v) for v in self.workspace_mm) or not (x1 > x0 and y1 > y0):
            raise EmulatorConfigError(f"workspace_mm must be x0 < x1, y0 < y1, got {self.workspace_mm!r}")
        if self.start_mm is not None:
            sx, sy = self.start_mm
            if not (x0 <= sx <= x1 and y0 <= sy <= y1):
                raise EmulatorConfigError(f"start_mm {self.start_mm!r} lies outside the workspace")
        if self.machine_origin not in ("workspace", "scene"):
            raise EmulatorConfigError(f"machine_origin must be 'workspace' or 'scene', got {self.machine_origin!r}")
        if not (self.eeprom_write_s >= 0 and math.isfinite(self.eeprom_write_s)):
            raise EmulatorConfigError(f"eeprom_write_s must be >= 0, got {self.eeprom_write_s!r}")
        for key in self.settings:
            if key not in _SETTING_IS_INT:
                raise EmulatorConfigError(f"settings: ${key} is not a GRBL 1.1 setting")


def _lround(value: float) -> int:
    """C's lround: to the nearest integer, halves away from zero (Python's round halves to even)."""
    return int(math.copysign(math.floor(abs(value) + 0.5), value))


def _fmt_float(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}"


def _read_float(text: str, i: int) -> tuple[float, int] | None:
    """GRBL's read_float: optional sign, digits and one decimal point; no exponent."""
    j = i
    if j < len(text) and text[j] in "+-":
        j += 1
    digits_start = j
    seen_point = False
    while j < len(text) and (text[j].isdigit() or (text[j] == "." and not seen_point)):
        if text[j] == ".":
            seen_point = True
        j += 1
    body = text[digits_start:j]
    if not body or body == ".":
        return None
    return float(text[i:j]), j


class GrblError(Exception):
    """Internal: a line failed with a GRBL status code."""

    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


@dataclass
class _Modal:
    motion: int = 0  # 0 = G0, 1 = G1
    inches: bool = False
    incremental: bool = False
    feed_mm_min: float = 0.0
    spindle: int = 5
    coolant: int = 9
    spindle_speed: float = 0.0
    tool: int = 0
    program: int = -1  # -1 running, 0/1 paused, 2/30 ended
    coord: int = 0  # 0..5: G54..G59


class GrblEmulator:
    """The emulated controller; see the module docstring for the behaviour."""

    def __init__(self, config: EmulatorConfig | None = None):
        self.config = cfg = config or EmulatorConfig()
        x0, y0, x1, y1 = cfg.workspace_mm
        self.settings = default_settings((x1 - x0, y1 - y0))
        for key, value in cfg.settings.items():
            self.settings[key] = value
        start = cfg.start_mm or ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
        # machine = scene - origin; the box [box_lo, box_lo + travel] in machine coordinates
        if cfg.machine_origin == "workspace":
            self.origin_mm = (x0, y0)
            self._box_lo = (0.0, 0.0)
            default_g54 = [0.0 - x0, 0.0 - y0, 0.0]  # (no negative zero)
        else:
            self.origin_mm = (0.0, 0.0)
            self._box_lo = (x0, y0)
            default_g54 = [0.0, 0.0, 0.0]
        self._coord_offsets = [default_g54] + [[0.0, 0.0, 0.0] for _ in range(5)]  # G54..G59 (EEPROM)
        self.planner = LookAhead(self._motion_limits(), self.scene_to_machine(*start))
        # physical carriage = believed machine position + slip: a power-up clears what GRBL
        # believes (sys_position = 0), the carriage stays where it is until homing finds it
        self._slip_mm = (0.0, 0.0)
        self.pins = ""  # triggered input pins (Pn:), set with set_pins()
        self.time_s = 0.0
        self._out = bytearray()
        self._rx = bytearray()
        self._line: list[str] = []
        self._line_flags: set[str] = set()
        self.rx_lost_bytes = 0
        self.state = "Idle"
        self._startup_lines = ["", ""]
        self._build_info = ""
        self._critical = False
        self._modal = _Modal()
        self._pending_motion: tuple[tuple[float, float, float], float, str] | None = None
        self._gc_target: tuple[float, float] | None = None  # the last motion's unrounded target
        self._pending_reply = False
        self._dwell_p: float | None = None
        self._dwell_until: float | None = None
        self._homing_phase: str | None = None
        self._homing_until = 0.0
        self._eeprom_busy_until = 0.0
        self._eeprom_reply: int | None = None
        self._status_requested = False
        self._hold_requested = False
        self._resume_requested = False
        self._jog_cancel_requested = False
        self._jog_cancel = False
        self._wco_counter = 0
        self._ovr_counter = 0
        self.power_on()
        if cfg.homed_at_start:
            self._slip_mm = (0.0, 0.0)
            self.planner.set_position(*self.scene_to_machine(*start))
            if self.state == "Alarm":
                self.state = "Idle"
                self._out.clear()
                self._out += BANNER

    # ------------------------------------------------------------------ public interface
    @property
    def position_mm(self) -> tuple[float, float]:
        """The physical carriage in the scene frame (what the World is stepped with)."""
        x, y = self.planner.position_mm
        return (x + self.origin_mm[0] + self._slip_mm[0], y + self.origin_mm[1] + self._slip_mm[1])

    @property
    def machine_position_mm(self) -> tuple[float, float]:
        """MPos x, y: where GRBL believes the carriage is (0, 0 after a power-up until $H), on
        the step grid."""
        return self._on_steps(*self.planner.position_mm)

    @property
    def position_known(self) -> bool:
        """False after a power-up until homing: MPos is not where the carriage is."""
        return self._slip_mm == (0.0, 0.0)

    @property
    def rx_buffered_bytes(self) -> int:
        """Bytes waiting in the 128-byte serial receive buffer (what `Bf:` reports as used)."""
        return len(self._rx)

    def set_pins(self, pins: str) -> None:
        """Fault injection: the input pins now triggered (`Pn:` letters X Y Z limits, P probe,
        D door, H feed hold, R reset, S cycle start). A newly pressed H is a feed hold, S a cycle
        start, R a reset (the control pins' interrupt); a limit with $21=1 is ALARM:1."""
        pins = "".join(c for c in "PXYZDRHS" if c in pins)
        new = set(pins) - set(self.pins)
        self.pins = pins
        if "H" in new:
            self._hold_requested = True
        if "S" in new:
            self._resume_requested = True
        if "R" in new:
            self._soft_reset()
        if new & set("XYZ") and self.settings[21] and self._moving():
            self.trigger_alarm(ALARM_HARD_LIMIT)

    def scene_to_machine(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        return (x_mm - self.origin_mm[0], y_mm - self.origin_mm[1])

    def _on_steps(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """A machine position on the step grid ($100, $101 steps/mm): GRBL's planner rounds every
        target to whole steps (`lround`, planner.c plan_buffer_line) and reports the step counters
        over steps/mm (report.c report_realtime_status, system.c
        system_convert_array_steps_to_mpos). A $100 or $101 of 0, which GRBL accepts and which
        leaves that axis unable to move, is not emulated (`$100=0` is error:3 here); should one
        come in with the settings, the axis stays continuous."""
        sx, sy = self.settings[100], self.settings[101]
        return (_lround(x_mm * sx) / sx if sx > 0 else x_mm, _lround(y_mm * sy) / sy if sy > 0 else y_mm)

    def _parser_position(self) -> tuple[float, float]:
        """Where G91 increments and G10 L20 start from: GRBL's parser keeps the programmed target
        unrounded (gc_state.position) until it resynchronises with the step counters (after a
        reset, a jog cancel, homing), when the machine's planned end is no longer that target
        rounded to steps."""
        end = self.planner.planned_end_mm
        if self._gc_target is not None and self._on_steps(*self._gc_target) == end:
            return self._gc_target
        return end

    @property
    def wco_mm(self) -> tuple[float, float, float]:
        """The work coordinate offset of the selected system (G92 and tool offsets are not
        emulated): WPos = MPos - WCO."""
        o = self._coord_offsets[self._modal.coord]
        return (o[0], o[1], o[2])

    def read(self) -> bytes:
        """Bytes the controller has sent since the last call."""
        data = bytes(self._out)
        self._out.clear()
        return data

    def power_on(self) -> None:
        """A hard reset (power-up, or the DTR pulse of opening the port): GRBL's main() clears
        the machine position; the carriage stays where it is (see position_known)."""
        self._critical = False
        self.planner.abort()
        mx, my = self.planner.position_mm
        self._slip_mm = (mx + self._slip_mm[0], my + self._slip_mm[1])
        self.planner.set_position(0.0, 0.0)
        lock = self.config.homing_lock and bool(self.settings[22])
        self.state = "Alarm" if lock else "Idle"
        self._reinit()

    def receive(self, data: bytes | bytearray | Iterable[int]) -> None:
        """Bytes from the host, as the serial receive interrupt sees them."""
        for byte in bytes(data):
            if self.time_s < self._eeprom_busy_until:
                self.rx_lost_bytes += 1  # interrupts off during the EEPROM write
                continue
            if self._realtime(byte):
                continue
            if len(self._rx) >= RX_BUFFER_BYTES:
                self.rx_lost_bytes += 1
                continue
            self._rx.append(byte)
            # The board parses far faster than the UART delivers: consume as bytes arrive.
            self._process_rx()

    def step(self, dt_s: float) -> None:
        """Advance the controller by dt_s: real-time requests, motion, the main loop."""
        self._execute_realtime()
        self.planner.step(dt_s)
        self.time_s += dt_s
        self._after_motion()
        self._execute_realtime()
        self._blocked()  # completes waiting lines (motion, dwell) even when nothing arrives
        self._process_rx()

    def trigger_alarm(self, code: int) -> None:
        """Fault injection: raise ALARM:code now. Codes 1 and 2 are critical (hard/soft limit:
        the machine stops at once, only a reset is accepted)."""
        if code in CRITICAL_ALARMS:
            self.planner.abort()
            self._pending_motion = None
            self._critical = True
            self.state = "Alarm"
            self._emit(f"ALARM:{code}")
            self._emit("[MSG:Reset to continue]")
        else:
            if self._moving():
                self.planner.abort()
            self._pending_motion = None
            self.state = "Alarm"
            self._emit(f"ALARM:{code}")

    def status_report(self) -> str:
        """The status line GRBL would send now (without CR LF)."""
        mask = int(self.settings[10])
        inches = bool(self.settings[13])
        x, y = self.machine_position_mm
        pos = (x, y, 0.0)
        wco = self.wco_mm
        if not mask & 1:
            pos = (x - wco[0], y - wco[1], 0.0 - wco[2])
        scale, dec = (1.0 / MM_PER_INCH, 4) if inches else (1.0, 3)
        coords = ",".join(_fmt_float(v * scale, dec) for v in pos)
        parts = [self._state_text(), ("MPos:" if mask & 1 else "WPos:") + coords]
        if mask & 2:
            parts.append(f"Bf:{self.planner.free_blocks},{RX_BUFFER_BYTES - len(self._rx)}")
        feed = self.planner.speed_mm_s * 60.0
        if inches:
            parts.append(f"FS:{feed / MM_PER_INCH:.1f},{self._spindle_rpm():.0f}")
        else:
            parts.append(f"FS:{feed:.0f},{self._spindle_rpm():.0f}")
        if self.pins:
            parts.append("Pn:" + self.pins)
        busy = self.state in ("Home", "Run", "Hold", "Jog")
        if self._wco_counter > 0:
            self._wco_counter -= 1
        else:
            self._wco_counter = (30 if busy else 10) - 1
            if self._ovr_counter == 0:
                self._ovr_counter = 1
            parts.append("WCO:" + ",".join(_fmt_float(v * scale, dec) for v in wco))
        if self._ovr_counter > 0:
            self._ovr_counter -= 1
        else:
            self._ovr_counter = (20 if busy else 10) - 1
            ov = f"Ov:{self.planner.feed_override_pct},{self.planner.rapid_override_pct},100"
            parts.append(ov)
            acc = ("S" if self._modal.spindle == 3 else "C" if self._modal.spindle == 4 else "") + (
                "F" if self._modal.coolant == 8 else ""
            )
            if acc:
                parts.append("A:" + acc)
        return "<" + "|".join(parts) + ">"

    # ------------------------------------------------------------------ internals
    def _motion_limits(self) -> MotionLimits:
        s = self.settings
        return MotionLimits(
            vmax_mm_s=(s[110] / 60.0, s[111] / 60.0),
            amax_mm_s2=(s[120], s[121]),
            junction_deviation_mm=s[11],
        )

    def _travel_box(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """The soft-limit box in machine coordinates."""
        x0, y0 = self._box_lo
        s = self.settings
        return (x0, x0 + s[130]), (y0, y0 + s[131]), (-s[132], 0.0)

    def _within_travel(self, target: tuple[float, float, float]) -> bool:
        """system_check_travel_limits: float32 targets against float32 bounds, no tolerance."""
        f32 = np.float32
        return all(f32(lo) <= f32(v) <= f32(hi) for v, (lo, hi) in zip(target, self._travel_box(), strict=True))

    def _spindle_rpm(self) -> float:
        return self._modal.spindle_speed if self._modal.spindle in (3, 4) else 0.0

    def _emit(self, line: str) -> None:
        self._out += line.encode("latin-1") + b"\r\n"

    def _reply(self, code: int) -> None:
        self._emit("ok" if code == 0 else f"error:{code}")

    def _moving(self) -> bool:
        return self.state in ("Run", "Jog", "Home") or (
            self.state == "Hold" and not self.planner.hold_complete
        )

    def _state_text(self) -> str:
        if self.state == "Hold":
            if self._jog_cancel:
                return "Jog"  # GRBL keeps printing Jog during a jog cancel
            return "Hold:0" if self.planner.hold_complete else "Hold:1"
        return self.state

    def _reinit(self) -> None:
        """GRBL's re-initialisation after a reset: buffers, parser, banner."""
        self.planner.abort()
        self.planner.set_limits(self._motion_limits())
        self.planner.set_overrides(100, 100)
        self._rx.clear()
        self._line = []
        self._line_flags = set()
        self._modal = _Modal()
        self._pending_motion = None
        self._pending_reply = False
        self._dwell_p = None
        self._dwell_until = None
        self._homing_phase = None
        self._homing_until = 0.0
        self._eeprom_reply = None
        self._status_requested = False
        self._hold_requested = False
        self._resume_requested = False
        self._jog_cancel_requested = False
        self._jog_cancel = False
        self._wco_counter = 0
        self._ovr_counter = 0
        self._out += BANNER
        if self.state in ("Alarm", "Sleep"):
            self.state = "Alarm"
            self._emit("[MSG:'$H'|'$X' to unlock]")
        else:
            self.state = "Idle"
            for line in self._startup_lines:
                if line:
                    code = self._execute_gcode(line, startup=True)
                    self._out += f">{line}:".encode() + (b"ok" if code == 0 else f"error:{code}".encode()) + b"\r\n"

    def _soft_reset(self) -> None:
        if self._homing_phase is not None:
            self.planner.abort()
            self.state = "Alarm"
            self._emit(f"ALARM:{ALARM_HOMING_FAIL_RESET}")
        elif self._moving():
            self.planner.abort()
            self.state = "Alarm"
            self._emit(f"ALARM:{ALARM_ABORT_CYCLE}")
        elif self._critical:
            self.state = "Alarm"
        self._critical = False
        self._reinit()

    # real-time bytes ----------------------------------------------------------
    def _realtime(self, byte: int) -> bool:
        if byte == CMD_RESET:
            self._soft_reset()
            return True
        if byte == CMD_STATUS:
            self._status_requested = True
            return True
        if byte == CMD_HOLD:
            self._hold_requested = True
            return True
        if byte == CMD_RESUME:
            self._resume_requested = True
            return True
        if byte >= 0x80:
            if byte == CMD_JOG_CANCEL:
                self._jog_cancel_requested = True
            elif 0x90 <= byte <= 0x97:
                self._override(byte)
            # other extended-ASCII bytes are thrown away, never buffered
            return True
        return False

    def _override(self, byte: int) -> None:
        p = self.planner
        feed, rapid = p.feed_override_pct, p.rapid_override_pct
        if byte == 0x90:
            feed = 100
        elif byte == 0x91:
            feed += 10
        elif byte == 0x92:
            feed -= 10
        elif byte == 0x93:
            feed += 1
        elif byte == 0x94:
            feed -= 1
        elif byte == 0x95:
            rapid = 100
        elif byte == 0x96:
            rapid = 50
        elif byte == 0x97:
            rapid = 25
        p.set_overrides(feed, rapid)
        self._ovr_counter = 0

    def _execute_realtime(self) -> None:
        if self._critical:
            # Critical alarm: everything but a reset is ignored, status reports included.
            self._status_requested = self._hold_requested = self._resume_requested = False
            self._jog_cancel_requested = False
            return
        if self._hold_requested or self._jog_cancel_requested:
            hold = self._hold_requested
            self._hold_requested = self._jog_cancel_requested = False
            if self.state == "Jog":
                self._jog_cancel = True
                self.state = "Hold"
                self.planner.cancel()
            elif hold and self.state == "Run":
                self.state = "Hold"
                self.planner.hold()
            elif hold and self.state == "Idle":
                self.state = "Hold"
                self.planner.hold()
        if self._resume_requested:
            self._resume_requested = False
            if self.state == "Hold" and self.planner.hold_complete and not self._jog_cancel:
                self.planner.resume()
                self.state = "Run" if self.planner.queued else "Idle"
        self._after_motion()
        if self._status_requested and self.state != "Home":
            self._status_requested = False
            self._emit(self.status_report())

    def _after_motion(self) -> None:
        p = self.planner
        if self.state == "Hold" and self._jog_cancel and p.state == "Idle":
            self._jog_cancel = False
            self.state = "Idle"
        elif self.state in ("Run", "Jog") and p.state == "Idle":
            self.state = "Idle"
        if self._homing_phase == "seek" and p.state == "Idle":
            self._homing_phase = "locate"
            s = self.settings
            self._homing_until = self.time_s + 2.0 * s[27] / max(s[24], 1.0) * 60.0
        if self._homing_phase == "locate" and self.time_s >= self._homing_until:
            self._homing_phase = None
            # limits.c: the homed axes' position is set (0 with HOMING_FORCE_SET_ORIGIN)
            self._slip_mm = (0.0, 0.0)
            self.planner.set_position(*self._box_lo)
            self.state = "Idle"
            self._reply(0)
        if self._dwell_p is not None and p.state == "Idle" and self.state != "Hold":
            # The dwell starts once the planner has emptied (GRBL synchronises first).
            self._dwell_until = self.time_s + self._dwell_p
            self._dwell_p = None
        if self._eeprom_reply is not None and self.time_s >= self._eeprom_busy_until:
            self._reply(self._eeprom_reply)
            self._eeprom_reply = None

    # main loop ------------------------------------------------------------------
    def _blocked(self) -> bool:
        """True while the main loop cannot take the next line; completes waiting lines."""
        if self._critical or self.state == "Sleep":
            return True
        if self.state == "Hold" and (self._jog_cancel or self.planner.hold_complete):
            return True  # GRBL's suspend loop: no line is parsed until `~`, the cancel's end or a reset
        if self._homing_phase is not None or self._eeprom_reply is not None:
            return True
        if self._pending_motion is not None:
            self._try_pending_motion()
            if self._pending_motion is not None:
                return True
        if self._dwell_p is not None:
            return True
        if self._dwell_until is not None:
            if self.time_s < self._dwell_until:
                return True
            self._dwell_until = None
            self._reply(0)
        return False

    def _process_rx(self) -> None:
        while self._rx and not self._blocked():
            c = chr(self._rx.pop(0))
            if c in "\r\n":
                # protocol.c:81: real-time requests are executed before a line is; a hold or a
                # jog cancel then suspends the main loop with the line still unparsed
                self._execute_realtime()
                if self._blocked():
                    self._rx.insert(0, ord(c))
                    break
                self._end_of_line()
                continue
            flags = self._line_flags
            if "paren" in flags:
                if c == ")":
                    flags.discard("paren")
            elif "semicolon" in flags:
                pass
            elif c <= " " or c == "/":
                pass
            elif c == "(":
                flags.add("paren")
            elif c == ";":
                flags.add("semicolon")
            elif len(self._line) >= LINE_BUFFER_CHARS - 1:
                flags.add("overflow")
            else:
                self._line.append(c.upper() if "a" <= c <= "z" else c)

    def _end_of_line(self) -> None:
        line = "".join(self._line)
        overflow = "overflow" in self._line_flags
        self._line = []
        self._line_flags = set()
        if overflow:
            self._reply(ERR_OVERFLOW)
            return
        if not line:
            self._reply(0)
            return
        if line[0] == "$":
            code = self._system_command(line)
        elif self.state in ("Alarm", "Jog", "Sleep"):
            code = ERR_SYSTEM_GC_LOCK
        else:
            code = self._execute_gcode(line)
        if code is not None:
            self._reply(code)

    # '$' commands -------------------------------------------------------------
    def _system_command(self, line: str) -> int | None:
        """Returns the status code to reply, or None when the reply comes later."""
        if len(line) == 1:
            self._emit("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
            return 0
        c = line[1]
        if c == "J":
            if self.state not in ("Idle", "Jog"):
                return ERR_IDLE_ERROR
            if len(line) < 3 or line[2] != "=":
                return ERR_INVALID_STATEMENT
            return self._execute_gcode(line[3:], jog=True)
        if c in "$GCX":
            if len(line) != 2:
                return ERR_INVALID_STATEMENT
            if c == "$":
                if self.state in ("Run", "Hold"):
                    return ERR_IDLE_ERROR
                for key, is_int in _SETTING_IS_INT.items():
                    self._emit(f"${key}={self._fmt_setting(key, is_int)}")
                return 0
            if c == "G":
                m = self._modal
                fmt_feed = _fmt_float(m.feed_mm_min / (MM_PER_INCH if m.inches else 1.0), 0 if not m.inches else 1)
                prog = {0: "M0 ", 1: "M1 ", 2: "M2 ", 30: "M30 "}.get(m.program, "")
                self._emit(
                    f"[GC:G{m.motion} G{54 + m.coord} G17 {'G20' if m.inches else 'G21'} "
                    f"{'G91' if m.incremental else 'G90'} G94 {prog}M{m.spindle} M{m.coolant} "
                    f"T{m.tool} F{fmt_feed} S{m.spindle_speed:.0f}]"
                )
                return 0
            if c == "C":
                if self.state == "Check":
                    self._emit("[MSG:Disabled]")
                    self._reply(0)
                    self.state = "Idle"
                    self._reinit()
                    return None
                if self.state != "Idle":
                    return ERR_IDLE_ERROR
                self.state = "Check"
                self._emit("[MSG:Enabled]")
                return 0
            if self.state == "Alarm":  # $X
                self._emit("[MSG:Caution: Unlocked]")
                self.state = "Idle"
            return 0
        if self.state not in ("Idle", "Alarm"):
            return ERR_IDLE_ERROR
        if line == "$#":
            for k, off in enumerate(self._coord_offsets):
                self._emit(f"[G{54 + k}:" + ",".join(f"{v:.3f}" for v in off) + "]")
            for name in ("G28", "G30", "G92"):
                self._emit(f"[{name}:0.000,0.000,0.000]")
            self._emit("[TLO:0.000]")
            self._emit("[PRB:0.000,0.000,0.000:0]")
            return 0
        if line == "$H":
            if not self.settings[22]:
                return ERR_SETTING_DISABLED
            return self._start_homing()
        if line == "$SLP":
            self.planner.abort()
            self.state = "Sleep"
            self._emit("[MSG:Sleeping]")
            return 0
        if line == "$I":
            self._emit(f"[VER:{VERSION}.{BUILD_DATE}:{self._build_info}]")
            codes = "VZ" if self.config.machine_origin == "workspace" else "V"
            if not self.config.homing_lock:
                codes += "L"  # built without HOMING_INIT_LOCK
            self._emit(f"[OPT:{codes},{self.planner.limits.planner_blocks},{RX_BUFFER_BYTES}]")
            return 0
        if line.startswith("$I="):
            self._build_info = line[3:]
            return self._eeprom_write()
        if line.startswith("$RST="):
            what = line[5:]
            if what not in ("$", "#", "*"):
                return ERR_INVALID_STATEMENT
            if what in ("$", "*"):
                x0, y0, x1, y1 = self.config.workspace_mm
                self.settings = default_settings((x1 - x0, y1 - y0))
                self.settings.update(self.config.settings)
            if what == "*":
                self._startup_lines = ["", ""]
            self._emit("[MSG:Restoring defaults]")
            self._reply(0)
            self._reinit()
            return None
        if line == "$N":
            for i, text in enumerate(self._startup_lines):
                self._emit(f"$N{i}={text}")
            return 0
        if line.startswith("$N"):
            parsed = _read_float(line, 2)
            if parsed is None:
                return ERR_BAD_NUMBER_FORMAT
            idx, j = parsed
            if j >= len(line) or line[j] != "=":
                return ERR_INVALID_STATEMENT
            if idx not in (0, 1):
                return ERR_INVALID_STATEMENT
            text = line[j + 1 :]
            if text:
                code = self._execute_gcode(text, check_only=True)
                if code:
                    return code
            self._startup_lines[int(idx)] = text
            return self._eeprom_write()
        # $x=value
        parsed = _read_float(line, 1)
        if parsed is None:
            return ERR_BAD_NUMBER_FORMAT
        number, j = parsed
        if j >= len(line) or line[j] != "=":
            return ERR_INVALID_STATEMENT
        parsed_value = _read_float(line, j + 1)
        if parsed_value is None:
            return ERR_BAD_NUMBER_FORMAT
        value, k = parsed_value
        if k != len(line) or number > 255 or number != int(number):
            return ERR_INVALID_STATEMENT
        code = self._store_setting(int(number), value)
        if code:
            return code
        return self._eeprom_write()

    def _eeprom_write(self) -> int | None:
        if self.config.eeprom_write_s <= 0:
            return 0
        self._eeprom_busy_until = self.time_s + self.config.eeprom_write_s
        self._eeprom_reply = 0
        return None

    def _fmt_setting(self, key: int, is_int: bool) -> str:
        value = self.settings[key]
        return str(round(value)) if is_int else f"{value:.3f}"

    def _store_setting(self, key: int, value: float) -> int:
        if value < 0:
            return ERR_NEGATIVE_VALUE
        if key not in _SETTING_IS_INT:
            return ERR_INVALID_STATEMENT
        if _SETTING_IS_INT[key]:
            value = float(int(value))  # GRBL truncates to an integer
            if key in _BOOL_SETTINGS:
                value = 1.0 if value else 0.0
        if key == 0 and value < 3:
            return ERR_SETTING_STEP_PULSE_MIN
        if key == 20 and value and not self.settings[22]:
            return ERR_SOFT_LIMIT_ERROR
        if key in (110, 111, 112, 120, 121, 122, 100, 101, 102) and value <= 0:
            return ERR_INVALID_STATEMENT
        self.settings[key] = value
        if key == 22 and not value:
            self.settings[20] = 0.0  # disabling homing forces soft limits off
        if key in (11, 110, 111, 120, 121):
            self.planner.set_limits(self._motion_limits())
        return 0

    def _start_homing(self) -> int | None:
        x0, y0 = self._box_lo  # the machine zero's corner of the box: where the switches are
        self.state = "Home"
        self._homing_phase = "seek"
        feed = self.settings[25]
        # seek the physical switches: in believed coordinates they lie at box - slip
        tx, ty = x0 - self._slip_mm[0], y0 - self._slip_mm[1]
        if not self.planner.queue_line(tx, ty, feed, kind="system"):
            self._homing_phase = "locate"
            s = self.settings
            self._homing_until = self.time_s + 2.0 * s[27] / max(s[24], 1.0) * 60.0
        return None

    # G-code -------------------------------------------------------------------
    def _parse_words(self, text: str) -> list[tuple[str, float, str]]:
        words = []
        i = 0
        while i < len(text):
            letter = text[i]
            if not ("A" <= letter <= "Z"):
                raise GrblError(ERR_EXPECTED_COMMAND_LETTER)
            parsed = _read_float(text, i + 1)
            if parsed is None:
                raise GrblError(ERR_BAD_NUMBER_FORMAT)
            value, j = parsed
            words.append((letter, value, text[i + 1 : j]))
            i = j
        return words

    def _execute_gcode(
        self, text: str, *, jog: bool = False, startup: bool = False, check_only: bool = False
    ) -> int | None:
        try:
            return self._gcode(text, jog=jog, check_only=check_only)
        except GrblError as exc:
            return exc.code

    def _gcode(self, text: str, *, jog: bool, check_only: bool) -> int | None:
        words = self._parse_words(text)
        groups: dict[str, int] = {}
        values: dict[str, float] = {}
        motion: int | None = None
        non_modal: int | None = None
        units: bool | None = None
        distance: bool | None = None
        coord: int | None = None
        g53 = False
        m_words: list[int] = []
        for letter, value, _raw in words:
            if letter in "GM":
                ival = int(value)
                mantissa = round((value - ival) * 100)
                if letter == "G":
                    group = self._g_group(ival)
                    if mantissa != 0:
                        raise GrblError(ERR_COMMAND_VALUE_NOT_INTEGER if group else ERR_UNSUPPORTED_COMMAND)
                    if group is None:
                        raise GrblError(ERR_UNSUPPORTED_COMMAND)
                    if group in groups:
                        raise GrblError(ERR_MODAL_GROUP_VIOLATION)
                    groups[group] = ival
                    if group == "motion":
                        motion = ival
                    elif group == "non_modal":
                        if ival == 53:
                            g53 = True
                        non_modal = ival
                    elif group == "coord":
                        coord = ival - 54
                    elif group == "units":
                        units = ival == 20
                    elif group == "distance":
                        distance = ival == 91
                else:
                    if mantissa != 0:
                        raise GrblError(ERR_COMMAND_VALUE_NOT_INTEGER)
                    group = self._m_group(ival)
                    if group is None:
                        raise GrblError(ERR_UNSUPPORTED_COMMAND)
                    if group in groups:
                        raise GrblError(ERR_MODAL_GROUP_VIOLATION)
                    groups[group] = ival
                    m_words.append(ival)
            elif letter in "FLNPSTXYZ":
                if letter in values:
                    raise GrblError(ERR_WORD_REPEATED)
                if letter in "FLNPST" and value < 0:
                    raise GrblError(ERR_NEGATIVE_VALUE)
                if letter in "LNT" and value != int(value):
                    raise GrblError(ERR_COMMAND_VALUE_NOT_INTEGER)
                values[letter] = value
            else:
                raise GrblError(ERR_UNSUPPORTED_COMMAND)
        if "N" in values and values["N"] > 9_999_999:
            raise GrblError(ERR_INVALID_LINE_NUMBER)
        m = self._modal
        inches = m.inches if units is None else units
        incremental = m.incremental if distance is None else distance
        axis_given = any(a in values for a in "XYZ")
        if jog:
            if "F" not in values:
                raise GrblError(ERR_UNDEFINED_FEED_RATE)
            if axis_given and values["F"] == 0:
                raise GrblError(ERR_UNDEFINED_FEED_RATE)  # G1 needs a feed (gcode.c)
            unused = set(values) - set("XYZFN") - (set("P") if non_modal == 4 else set())
            if unused:
                raise GrblError(ERR_UNUSED_WORDS)
            if set(groups) - {"units", "distance", "non_modal"} or non_modal not in (None, 53):
                raise GrblError(ERR_INVALID_JOG_COMMAND)
            feed = values["F"] * (MM_PER_INCH if inches else 1.0)
            target = self._target(values, inches, incremental, g53)
            if self.settings[20] and not self._within_travel(target):
                return ERR_TRAVEL_EXCEEDED
            # GRBL never plans below its minimum feed (1 mm/min), F0 included.
            return self._queue_motion(target, max(feed, self.planner.limits.min_feed_mm_min), "jog")
        # --- regular G-code
        if non_modal in (28, 30, 92):
            raise GrblError(ERR_UNSUPPORTED_COMMAND)  # not emulated
        dwell = non_modal == 4
        if dwell and "P" not in values:
            raise GrblError(ERR_VALUE_WORD_MISSING)
        if non_modal == 10:
            return self._g10(values, inches, motion is not None and axis_given, check_only)
        motion_mode = m.motion if motion is None else motion
        if g53 and motion_mode not in (0, 1):
            raise GrblError(ERR_G53_INVALID_MOTION_MODE)
        feed_mm_min = m.feed_mm_min
        if "F" in values:
            feed_mm_min = values["F"] * (MM_PER_INCH if inches else 1.0)
        if axis_given and motion_mode == 1 and feed_mm_min <= 0:
            raise GrblError(ERR_UNDEFINED_FEED_RATE)
        unused = set(values) - set("FNST") - (set("XYZ") if axis_given else set())
        if dwell:
            unused.discard("P")
        if unused:
            raise GrblError(ERR_UNUSED_WORDS)
        if check_only:
            return 0
        if coord is not None and coord != m.coord:
            m.coord = coord
            self._wco_counter = 0  # a changed offset shows in the next report
        move_to = self._target(values, inches, incremental, g53) if axis_given else None
        # Commit the modal state.
        m.inches = inches
        m.incremental = incremental
        m.motion = motion_mode
        m.feed_mm_min = feed_mm_min
        if "S" in values:
            m.spindle_speed = values["S"]
        if "T" in values:
            m.tool = int(values["T"])
        for code in m_words:
            if code in (3, 4, 5):
                m.spindle = code
            elif code in (8, 9):
                m.coolant = code
        program_end = any(code in (2, 30) for code in m_words)
        if dwell:
            if self.state == "Check":
                return 0  # check mode ignores dwells
            self._dwell_p = values["P"]
            self._after_motion()
            return None  # the ok comes when the dwell has ended
        if move_to is not None:
            if self.settings[20] and not self._within_travel(move_to):
                self._soft_limit_alarm()
                return None
            if self.state == "Check":
                return 0
            kind = "rapid" if motion_mode == 0 else "feed"
            feed = 1e9 if motion_mode == 0 else feed_mm_min
            status = self._queue_motion(move_to, feed, kind)
            if program_end and status == 0:
                self._program_end()
            return status
        if program_end:
            self._program_end()
        return 0

    def _program_end(self) -> None:
        m = self._modal
        m.motion = 1
        m.incremental = False
        m.spindle = 5
        m.coolant = 9
        self._emit("[MSG:Pgm End]")

    def _soft_limit_alarm(self) -> None:
        if self._moving():
            self.planner.abort()
        self._pending_motion = None
        self._critical = True
        self.state = "Alarm"
        self._emit(f"ALARM:{ALARM_SOFT_LIMIT}")
        self._emit("[MSG:Reset to continue]")

    @staticmethod
    def _g_group(code: int) -> str | None:
        if code in (0, 1):
            return "motion"
        if code in (4, 10, 28, 30, 53, 92):
            return "non_modal"
        if code == 17:
            return "plane"
        if code in (20, 21):
            return "units"
        if code in (90, 91):
            return "distance"
        if code == 94:
            return "feed_mode"
        if 54 <= code <= 59:
            return "coord"
        return None

    @staticmethod
    def _m_group(code: int) -> str | None:
        if code in (0, 1, 2, 30):
            return "program"
        if code in (3, 4, 5):
            return "spindle"
        if code in (8, 9):
            return "coolant"
        return None

    def _target(self, values: dict[str, float], inches: bool, incremental: bool, g53: bool = False) -> tuple[float, float, float]:
        """The machine-coordinate target of a block: G53 absolute machine, else G90 work
        coordinates (plus the work offset) or G91 increments from the parser's position."""
        # in float32, as the AVR computes it (read_float, MM_PER_INCH, coord offsets)
        f32 = np.float32
        scale = f32(MM_PER_INCH) if inches else f32(1.0)
        base = (*self._parser_position(), 0.0)
        wco = self.wco_mm
        out = []
        for i, axis in enumerate("XYZ"):
            if axis in values:
                v = f32(values[axis]) * scale
                if g53:
                    out.append(float(v))
                elif incremental:
                    out.append(float(f32(base[i]) + v))
                else:
                    out.append(float(v + f32(wco[i])))
            else:
                out.append(base[i])
        return (out[0], out[1], out[2])

    def _g10(self, values: dict[str, float], inches: bool, motion_with_axes: bool, check_only: bool) -> int | None:
        """G10 L2 Pn (set offset n) / G10 L20 Pn (offset so that the current position reads
        the values); P0 is the active system. Stored as in EEPROM."""
        if "L" not in values or "P" not in values:
            raise GrblError(ERR_VALUE_WORD_MISSING)
        if int(values["L"]) not in (2, 20):
            raise GrblError(ERR_UNSUPPORTED_COMMAND)
        if motion_with_axes:
            raise GrblError(24)  # both want the axis words
        p = int(values["P"])
        if values["P"] != p or p > 6:
            raise GrblError(ERR_UNSUPPORTED_COORD_SYS)
        axes = [i for i, a in enumerate("XYZ") if a in values]
        if not axes:
            raise GrblError(ERR_NO_AXIS_WORDS)
        unused = set(values) - set("LPXYZN")
        if unused:
            raise GrblError(ERR_UNUSED_WORDS)
        if check_only or self.state == "Check":
            return 0
        idx = self._modal.coord if p == 0 else p - 1
        scale = MM_PER_INCH if inches else 1.0
        pos = (*self._parser_position(), 0.0)
        off = self._coord_offsets[idx]
        for i in axes:
            v = values["XYZ"[i]] * scale
            off[i] = v if int(values["L"]) == 2 else pos[i] - v
        if idx == self._modal.coord:
            self._wco_counter = 0
        return self._eeprom_write()

    def _queue_motion(self, target: tuple[float, float, float], feed_mm_min: float, kind: str) -> int | None:
        self._pending_motion = (target, feed_mm_min, kind)
        self._try_pending_motion()
        if self._pending_motion is None:
            return 0
        self._pending_reply = True  # the ok comes once a planner block is free
        return None

    def _try_pending_motion(self) -> None:
        if self._pending_motion is None:
            return
        if self.state == "Hold" and self._jog_cancel:
            return  # wait until the cancel has flushed the planner
        if self.planner.free_blocks <= 0:
            return
        (x, y, _z), feed, kind = self._pending_motion
        self._pending_motion = None
        self._gc_target = (x, y)
        # a target within half a step of the planned end is an empty block: ok, no motion
        queued = self.planner.queue_line(*self._on_steps(x, y), feed, kind=kind)  # type: ignore[arg-type]
        if queued:
            if kind == "jog" and self.state == "Idle":
                self.state = "Jog"
            elif kind in ("feed", "rapid") and self.state == "Idle":
                self.state = "Run"
        if self._pending_reply:
            self._pending_reply = False
            self._reply(0)
