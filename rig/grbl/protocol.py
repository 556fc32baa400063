"""GRBL 1.1 protocol, pure: building lines, parsing every reply form, the code tables.

Nothing here does I/O. `parse_line` turns one line received from the controller into a typed
reply (or raises `GrblParseError` naming what is wrong with it); the `*_line` builders produce
the text to send (without the trailing newline) and refuse values GRBL would reject.

Reference: the GRBL 1.1 "Interface", "Jogging" and "Commands" documents (gnea/grbl wiki and
doc/markdown), whose message forms, code tables and setting numbers are reproduced here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

# --- real-time bytes: never counted in the receive buffer, may be sent at any time -----------

STATUS_QUERY = b"?"
FEED_HOLD = b"!"
CYCLE_START = b"~"  # resume
SOFT_RESET = b"\x18"  # ctrl-x
SAFETY_DOOR = b"\x84"
JOG_CANCEL = b"\x85"
FEED_OV_RESET = b"\x90"
FEED_OV_COARSE_PLUS = b"\x91"
FEED_OV_COARSE_MINUS = b"\x92"
FEED_OV_FINE_PLUS = b"\x93"
FEED_OV_FINE_MINUS = b"\x94"
RAPID_OV_RESET = b"\x95"
RAPID_OV_MEDIUM = b"\x96"
RAPID_OV_LOW = b"\x97"
SPINDLE_OV_RESET = b"\x99"
SPINDLE_OV_COARSE_PLUS = b"\x9a"
SPINDLE_OV_COARSE_MINUS = b"\x9b"
SPINDLE_OV_FINE_PLUS = b"\x9c"
SPINDLE_OV_FINE_MINUS = b"\x9d"
SPINDLE_STOP = b"\x9e"
FLOOD_TOGGLE = b"\xa0"
MIST_TOGGLE = b"\xa1"

REALTIME_BYTES = frozenset(
    b[0]
    for b in (
        STATUS_QUERY, FEED_HOLD, CYCLE_START, SOFT_RESET, SAFETY_DOOR, JOG_CANCEL,
        FEED_OV_RESET, FEED_OV_COARSE_PLUS, FEED_OV_COARSE_MINUS, FEED_OV_FINE_PLUS,
        FEED_OV_FINE_MINUS, RAPID_OV_RESET, RAPID_OV_MEDIUM, RAPID_OV_LOW, SPINDLE_OV_RESET,
        SPINDLE_OV_COARSE_PLUS, SPINDLE_OV_COARSE_MINUS, SPINDLE_OV_FINE_PLUS,
        SPINDLE_OV_FINE_MINUS, SPINDLE_STOP, FLOOD_TOGGLE, MIST_TOGGLE,
    )
)

RX_BUFFER_BYTES = 128  # serial receive buffer of an AVR GRBL (127 usable)
PLANNER_BLOCKS = 15  # look-ahead planner blocks usable (16-slot ring)
LINE_MAX_CHARS = 80  # LINE_BUFFER_SIZE: longer lines give error:11

# --- code tables --------------------------------------------------------------------------

ERROR_CODES: dict[int, str] = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Numeric value format is not valid or missing an expected value.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "EEPROM read failed. Reset and restored to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE. Ensures smooth operation during a job.",
    9: "G-code locked out during alarm or jog state.",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded. Line was not processed and executed.",
    12: "Grbl '$' setting value exceeds the maximum step rate supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit.",
    15: "Jog target exceeds machine travel. Command ignored.",
    16: "Jog command with no '=' or contains prohibited g-code.",
    17: "Laser mode disabled. Requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "Two G-code commands that both require the use of the XYZ axis words were detected in the block.",
    25: "A G-code word was repeated in the block.",
    26: "A G-code command implicitly or explicitly requires XYZ axis words in the block, but none were detected.",
    27: "N line number value is not within the valid range of 1 - 9,999,999.",
    28: "A G-code command was sent, but is missing some required P or L value words in the line.",
    29: "Grbl supports six work coordinate systems G54-G59. G59.1, G59.2, and G59.3 are not supported.",
    30: "The G53 G-code command requires either a G0 seek or G1 feed motion mode to be active. A different motion was active.",
    31: "There are unused axis words in the block and G80 motion mode cancel is active.",
    32: "A G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane to trace the arc.",
    33: "The motion command has an invalid target. G2, G3, and G38.2 generates this error, if the arc is impossible to generate or if the probe target is the current position.",
    34: "A G2 or G3 arc, traced with the radius definition, had a mathematical error when computing the arc geometry.",
    35: "A G2 or G3 arc, traced with the offset definition, is missing the IJK offset word in the selected plane to trace the arc.",
    36: "There are unused, leftover G-code words that aren't used by any command in the block.",
    37: "The G43.1 dynamic tool length offset command cannot apply an offset to an axis other than its configured axis.",
    38: "Tool number greater than max supported value.",
}

ALARM_CODES: dict[int, str] = {
    1: "Hard limit triggered. Machine position is likely lost due to sudden and immediate halt. Re-homing is highly recommended.",
    2: "G-code motion target exceeds machine travel. Machine position safely retained. Alarm may be unlocked.",
    3: "Reset while in motion. Grbl cannot guarantee position. Lost steps are likely. Re-homing is highly recommended.",
    4: "Probe fail. The probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel for G38.2 and G38.4.",
    6: "Homing fail. Reset during active homing cycle.",
    7: "Homing fail. Safety door was opened during active homing cycle.",
    8: "Homing fail. Cycle failed to clear limit switch when pulling off. Try increasing pull-off setting or check wiring.",
    9: "Homing fail. Could not find limit switch within search distance.",
    10: "Homing fail. Second dual axis limit switch failed to trigger within configured search distance after first.",
}

# `$x` setting number -> (description, unit)
SETTINGS: dict[int, tuple[str, str]] = {
    0: ("Step pulse time", "microseconds"),
    1: ("Step idle delay", "milliseconds"),
    2: ("Step pulse invert", "mask"),
    3: ("Step direction invert", "mask"),
    4: ("Invert step enable pin", "boolean"),
    5: ("Invert limit pins", "boolean"),
    6: ("Invert probe pin", "boolean"),
    10: ("Status report options", "mask"),
    11: ("Junction deviation", "mm"),
    12: ("Arc tolerance", "mm"),
    13: ("Report in inches", "boolean"),
    20: ("Soft limits enable", "boolean"),
    21: ("Hard limits enable", "boolean"),
    22: ("Homing cycle enable", "boolean"),
    23: ("Homing direction invert", "mask"),
    24: ("Homing locate feed rate", "mm/min"),
    25: ("Homing search seek rate", "mm/min"),
    26: ("Homing switch debounce delay", "milliseconds"),
    27: ("Homing switch pull-off distance", "mm"),
    30: ("Maximum spindle speed", "RPM"),
    31: ("Minimum spindle speed", "RPM"),
    32: ("Laser-mode enable", "boolean"),
    100: ("X-axis steps per millimeter", "steps/mm"),
    101: ("Y-axis steps per millimeter", "steps/mm"),
    102: ("Z-axis steps per millimeter", "steps/mm"),
    110: ("X-axis maximum rate", "mm/min"),
    111: ("Y-axis maximum rate", "mm/min"),
    112: ("Z-axis maximum rate", "mm/min"),
    120: ("X-axis acceleration", "mm/sec^2"),
    121: ("Y-axis acceleration", "mm/sec^2"),
    122: ("Z-axis acceleration", "mm/sec^2"),
    130: ("X-axis maximum travel", "mm"),
    131: ("Y-axis maximum travel", "mm"),
    132: ("Z-axis maximum travel", "mm"),
}

# `[OPT:...]` build option letters
BUILD_OPTIONS: dict[str, str] = {
    "V": "Variable spindle enabled",
    "N": "Line numbers enabled",
    "M": "Mist coolant enabled",
    "C": "CoreXY enabled",
    "P": "Parking motion enabled",
    "Z": "Homing force origin enabled",
    "H": "Homing single axis enabled",
    "T": "Two limit switches on axis enabled",
    "D": "Spindle direction pin used as enable pin",
    "0": "Spindle enable off when speed is zero enabled",
    "S": "Software limit pin debouncing enabled",
    "R": "Parking override control enabled",
    "A": "Allow feed rate overrides in probe cycles",
    "+": "Safety door input pin enabled",
    "*": "Restore all EEPROM disabled",
    "$": "Restore EEPROM $ settings disabled",
    "#": "Restore EEPROM parameter data disabled",
    "I": "Build info write user string disabled",
    "E": "Force sync upon EEPROM write disabled",
    "W": "Force sync upon work coordinate offset change disabled",
    "L": "Homing initialization auto-lock disabled",
    "2": "Dual axis motors enabled",
}

STATES = ("Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep")
MOVING_STATES = frozenset({"Run", "Jog", "Home"})

PIN_LETTERS = frozenset("XYZAPDHRS")
ACCESSORY_LETTERS = frozenset("SCFM")


class GrblParseError(ValueError):
    """A line from the controller is not any GRBL 1.1 message form (names the line and why)."""


def error_meaning(code: int) -> str:
    return ERROR_CODES.get(code, f"unknown error code {code}")


def alarm_meaning(code: int) -> str:
    return ALARM_CODES.get(code, f"unknown alarm code {code}")


# --- reply types --------------------------------------------------------------------------


@dataclass(frozen=True)
class Ok:
    """`ok`: the oldest line in the receive buffer was parsed and executed (or queued)."""


@dataclass(frozen=True)
class ErrorReply:
    """`error:N`: the oldest line was rejected and purged."""

    code: int
    meaning: str


@dataclass(frozen=True)
class AlarmReply:
    """`ALARM:N`: the controller is in the alarm state."""

    code: int
    meaning: str


@dataclass(frozen=True)
class Banner:
    """`Grbl 1.1h ['$' for help]`: the controller (re)initialised."""

    version: str  # "1.1h"
    text: str


@dataclass(frozen=True)
class Status:
    """`<State|MPos:x,y,z|...>` real-time status report. Positions in report units ($13)."""

    state: str
    substate: int | None
    mpos: tuple[float, ...] | None
    wpos: tuple[float, ...] | None
    wco: tuple[float, ...] | None = None
    feed: float | None = None
    spindle: float | None = None
    planner_free: int | None = None  # Bf: available planner blocks
    rx_free: int | None = None  # Bf: available receive-buffer bytes
    line_number: int | None = None
    pins: str | None = None
    overrides: tuple[int, int, int] | None = None  # feed, rapid, spindle (%)
    accessories: str | None = None
    extra: tuple[tuple[str, str], ...] = ()  # fields a later firmware may add, kept verbatim


@dataclass(frozen=True)
class Setting:
    """`$x=val` from a `$$` print-out."""

    number: int
    value: float
    text: str  # the value as printed


@dataclass(frozen=True)
class StartupLine:
    """`$Nx=line` from a `$N` print-out."""

    index: int
    line: str


@dataclass(frozen=True)
class Message:
    """`[MSG:text]`: non-queried feedback."""

    text: str


@dataclass(frozen=True)
class ParserState:
    """`[GC:G0 G54 ...]`: the modal state from `$G`."""

    words: tuple[str, ...]


@dataclass(frozen=True)
class Help:
    """`[HLP:...]`: the `$` help text."""

    text: str


@dataclass(frozen=True)
class Version:
    """`[VER:1.1h.20190825:string]` from `$I`."""

    version: str
    user_string: str


@dataclass(frozen=True)
class BuildOptions:
    """`[OPT:VL,15,128]` from `$I`: option letters, planner blocks, receive-buffer bytes."""

    codes: str
    planner_blocks: int | None
    rx_buffer_bytes: int | None


@dataclass(frozen=True)
class Parameter:
    """`[G54:x,y,z]`, `[TLO:z]`, `[PRB:x,y,z:1]` from `$#`."""

    name: str
    values: tuple[float, ...]
    probe_success: bool | None = None


@dataclass(frozen=True)
class Echo:
    """`[echo:line]`: the pre-parsed line, when echo is compiled in."""

    text: str


@dataclass(frozen=True)
class StartupExecuted:
    """`>G54G20:ok` or `>line:error:N`: a startup line ran at initialisation."""

    line: str
    error_code: int | None  # None when it ran fine


Reply = (
    Ok | ErrorReply | AlarmReply | Banner | Status | Setting | StartupLine | Message
    | ParserState | Help | Version | BuildOptions | Parameter | Echo | StartupExecuted
)

# --- parsing ------------------------------------------------------------------------------

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_BANNER = re.compile(r"^Grbl (\d+\.\d+[a-z]?) \['\$' for help\]$")
_SETTING = re.compile(rf"^\$(\d+)=({_NUM})$")
_STARTUP = re.compile(r"^\$N(\d+)=(.*)$")
_INT = re.compile(r"^\d+$")
_PARAM_NAMES = frozenset({"G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92", "TLO", "PRB"})


def _floats(text: str, where: str, line: str, count: int | None = None) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise GrblParseError(f"{where}: bad number in {line!r}") from None
    if not all(re.fullmatch(_NUM, p) for p in parts) or not all(math.isfinite(v) for v in values):
        raise GrblParseError(f"{where}: bad number in {line!r}")
    if count is not None and len(values) != count:
        raise GrblParseError(f"{where}: expected {count} values in {line!r}")
    return values


def _code(text: str, kind: str, line: str) -> int:
    if not _INT.fullmatch(text):
        raise GrblParseError(f"{kind} code is not an integer in {line!r}")
    return int(text)


def parse_status(line: str) -> Status:
    """Parse one `<...>` status report (the chevrons included)."""
    if not (line.startswith("<") and line.endswith(">")):
        raise GrblParseError(f"status report not in chevrons: {line!r}")
    fields = line[1:-1].split("|")
    head = fields[0]
    state, _, sub = head.partition(":")
    if state not in STATES:
        raise GrblParseError(f"unknown machine state {state!r} in {line!r}")
    substate = _code(sub, "sub-state", line) if sub else None
    if len(fields) < 2:
        raise GrblParseError(f"status report without a position: {line!r}")
    values: dict[str, object] = {}
    extra: list[tuple[str, str]] = []
    seen: set[str] = set()
    for f in fields[1:]:
        name, sep, data = f.partition(":")
        if not sep:
            raise GrblParseError(f"status field {f!r} has no ':' in {line!r}")
        if name in seen:
            raise GrblParseError(f"status field {name} repeated in {line!r}")
        seen.add(name)
        if name in ("MPos", "WPos", "WCO"):
            v = _floats(data, name, line)
            if len(v) not in (3, 4):
                raise GrblParseError(f"{name}: expected 3 or 4 axes in {line!r}")
            values[name] = v
        elif name == "FS":
            feed, spindle = _floats(data, name, line, 2)
            values["feed"], values["spindle"] = feed, spindle
        elif name == "F":
            (values["feed"],) = _floats(data, name, line, 1)
        elif name == "Bf":
            blocks, rx = _floats(data, name, line, 2)
            if blocks != int(blocks) or rx != int(rx) or blocks < 0 or rx < 0:
                raise GrblParseError(f"Bf: expected two counts in {line!r}")
            values["planner_free"], values["rx_free"] = int(blocks), int(rx)
        elif name == "Ln":
            values["line_number"] = _code(data, "Ln", line)
        elif name == "Pn":
            if not data or not set(data) <= PIN_LETTERS:
                raise GrblParseError(f"Pn: unknown pin letters {data!r} in {line!r}")
            values["pins"] = data
        elif name == "Ov":
            ov = _floats(data, name, line, 3)
            if not all(o == int(o) for o in ov):
                raise GrblParseError(f"Ov: expected integer percentages in {line!r}")
            values["overrides"] = (int(ov[0]), int(ov[1]), int(ov[2]))
        elif name == "A":
            if not data or not set(data) <= ACCESSORY_LETTERS:
                raise GrblParseError(f"A: unknown accessory letters {data!r} in {line!r}")
            values["accessories"] = data
        elif re.fullmatch(r"[A-Za-z]+", name):
            extra.append((name, data))
        else:
            raise GrblParseError(f"bad status field {f!r} in {line!r}")
    if ("MPos" in values) == ("WPos" in values):
        raise GrblParseError(f"status report needs exactly one of MPos/WPos: {line!r}")
    return Status(
        state=state,
        substate=substate,
        mpos=values.get("MPos"),  # type: ignore[arg-type]
        wpos=values.get("WPos"),  # type: ignore[arg-type]
        wco=values.get("WCO"),  # type: ignore[arg-type]
        feed=values.get("feed"),  # type: ignore[arg-type]
        spindle=values.get("spindle"),  # type: ignore[arg-type]
        planner_free=values.get("planner_free"),  # type: ignore[arg-type]
        rx_free=values.get("rx_free"),  # type: ignore[arg-type]
        line_number=values.get("line_number"),  # type: ignore[arg-type]
        pins=values.get("pins"),  # type: ignore[arg-type]
        overrides=values.get("overrides"),  # type: ignore[arg-type]
        accessories=values.get("accessories"),  # type: ignore[arg-type]
        extra=tuple(extra),
    )


def _parse_bracket(line: str) -> Reply:
    body = line[1:-1]
    name, sep, data = body.partition(":")
    if not sep:
        raise GrblParseError(f"feedback message without a type: {line!r}")
    if name == "MSG":
        return Message(data)
    if name == "GC":
        words = tuple(data.split())
        if not words:
            raise GrblParseError(f"empty parser state: {line!r}")
        return ParserState(words)
    if name == "HLP":
        return Help(data)
    if name == "VER":
        version, _, user = data.partition(":")
        if not version:
            raise GrblParseError(f"empty version: {line!r}")
        return Version(version, user)
    if name == "OPT":
        parts = data.split(",")
        codes = parts[0]
        if not set(codes) <= set(BUILD_OPTIONS):
            raise GrblParseError(f"unknown build option letters in {line!r}")
        nums = [_code(p, "OPT", line) for p in parts[1:]]
        if len(nums) > 2:
            raise GrblParseError(f"too many OPT values in {line!r}")
        return BuildOptions(
            codes,
            nums[0] if len(nums) > 0 else None,
            nums[1] if len(nums) > 1 else None,
        )
    if name == "echo":
        return Echo(data)
    if name in _PARAM_NAMES:
        probe: bool | None = None
        if name == "PRB":
            coords, sep2, flag = data.rpartition(":")
            if not sep2 or flag not in ("0", "1"):
                raise GrblParseError(f"PRB needs a ':0' or ':1' suffix: {line!r}")
            probe, data = flag == "1", coords
        values = _floats(data, name, line)
        if name == "TLO" and len(values) != 1:
            raise GrblParseError(f"TLO: expected one value in {line!r}")
        if name != "TLO" and len(values) not in (3, 4):
            raise GrblParseError(f"{name}: expected 3 or 4 axes in {line!r}")
        return Parameter(name, values, probe)
    raise GrblParseError(f"unknown feedback message type {name!r}: {line!r}")


def parse_line(raw: str | bytes) -> Reply:
    """Parse one line from the controller (line ending optional). Raises GrblParseError."""
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("ascii")
        except UnicodeDecodeError:
            raise GrblParseError(f"non-ASCII bytes in line {raw!r}") from None
    line = raw.rstrip("\r\n")
    if not line:
        raise GrblParseError("empty line")
    if any(ord(c) < 0x20 or ord(c) > 0x7E for c in line):
        raise GrblParseError(f"control or non-ASCII characters in line {line!r}")
    if line == "ok":
        return Ok()
    if line.startswith("error:"):
        code = _code(line[6:], "error", line)
        return ErrorReply(code, error_meaning(code))
    if line.startswith("ALARM:"):
        code = _code(line[6:], "alarm", line)
        return AlarmReply(code, alarm_meaning(code))
    if line.startswith("<"):
        return parse_status(line)
    if line.startswith("[") and line.endswith("]"):
        return _parse_bracket(line)
    if line.startswith("$N"):
        m = _STARTUP.match(line)
        if not m:
            raise GrblParseError(f"bad startup line setting {line!r}")
        return StartupLine(int(m.group(1)), m.group(2))
    if line.startswith("$"):
        m = _SETTING.match(line)
        if not m:
            raise GrblParseError(f"bad setting line {line!r}")
        return Setting(int(m.group(1)), float(m.group(2)), m.group(2))
    if line.startswith(">"):
        body = line[1:]
        if body.endswith(":ok"):
            return StartupExecuted(body[:-3], None)
        head, sep, code_text = body.rpartition(":error:")
        if sep:
            return StartupExecuted(head, _code(code_text, "startup error", line))
        raise GrblParseError(f"startup line report without ':ok' or ':error:N': {line!r}")
    m = _BANNER.match(line)
    if m:
        return Banner(m.group(1), line)
    raise GrblParseError(f"not a GRBL 1.1 message: {line!r}")


# --- building lines -----------------------------------------------------------------------


def fmt(value: float, digits: int = 3) -> str:
    """A number as GRBL reads it: fixed point, no exponent, no negative zero."""
    if not math.isfinite(value):
        raise ValueError(f"not a finite number: {value!r}")
    text = f"{value:.{digits}f}"
    if float(text) == 0.0:
        text = f"{0.0:.{digits}f}"
    return text


def _check_line(line: str) -> str:
    if len(line) + 1 > LINE_MAX_CHARS:
        raise ValueError(f"line longer than {LINE_MAX_CHARS - 1} characters: {line!r}")
    return line


def jog_line(
    x_mm: float | None = None,
    y_mm: float | None = None,
    feed_mm_min: float = 0.0,
    *,
    z_mm: float | None = None,
    incremental: bool = False,
    machine_coords: bool = False,
) -> str:
    """`$J=G21G90X..Y..F..`: a jog in mm, absolute (work or machine coordinates) or incremental."""
    if not (math.isfinite(feed_mm_min) and feed_mm_min > 0):
        raise ValueError(f"jog feed must be a positive number of mm/min, got {feed_mm_min!r}")
    if machine_coords and incremental:
        raise ValueError("G53 (machine coordinates) cannot be combined with incremental G91")
    words = ["G21", "G91" if incremental else "G90"]
    if machine_coords:
        words.append("G53")
    axes = [(a, v) for a, v in (("X", x_mm), ("Y", y_mm), ("Z", z_mm)) if v is not None]
    if not axes:
        raise ValueError("a jog needs at least one axis word")
    words += [f"{a}{fmt(v)}" for a, v in axes]
    words.append(f"F{fmt(feed_mm_min, 1)}")
    return _check_line("$J=" + "".join(words))


def move_line(x_mm: float | None, y_mm: float | None, feed_mm_min: float | None = None) -> str:
    """`G1 X.. Y.. F..` (or `G0` without feed), absolute in mm."""
    axes = [(a, v) for a, v in (("X", x_mm), ("Y", y_mm)) if v is not None]
    if not axes:
        raise ValueError("a move needs at least one axis word")
    if feed_mm_min is None:
        head = "G21G90G0"
    else:
        if not (math.isfinite(feed_mm_min) and feed_mm_min > 0):
            raise ValueError(f"feed must be a positive number of mm/min, got {feed_mm_min!r}")
        head = "G21G90G1"
    body = "".join(f"{a}{fmt(v)}" for a, v in axes)
    tail = "" if feed_mm_min is None else f"F{fmt(feed_mm_min, 1)}"
    return _check_line(head + body + tail)


def setting_line(number: int, value: float) -> str:
    """`$x=val`. Known setting numbers only (a typo could write the wrong EEPROM cell)."""
    if number not in SETTINGS:
        raise ValueError(f"${number} is not a GRBL 1.1 setting")
    text = str(int(value)) if float(value).is_integer() else fmt(value)
    return _check_line(f"${number}={text}")


# --- settings -----------------------------------------------------------------------------


@dataclass(frozen=True)
class MachineSettings:
    """What `$$` says about the machine, in GRBL's units (mm, mm/min, mm/s^2)."""

    values: Mapping[int, float] = field(default_factory=dict)

    @classmethod
    def from_replies(cls, replies: list[Setting]) -> MachineSettings:
        return cls({r.number: r.value for r in replies})

    def _get(self, n: int) -> float:
        if n not in self.values:
            raise KeyError(f"${n} ({SETTINGS.get(n, ('?', ''))[0]}) missing from the $$ print-out")
        return float(self.values[n])

    def check_complete(self) -> None:
        """Raise KeyError naming the first setting the driver needs that `$$` did not give."""
        for n in (13, 20, 22, 23, 110, 111, 120, 121, 130, 131):
            self._get(n)

    @property
    def max_rate_mm_min(self) -> tuple[float, float]:
        return self._get(110), self._get(111)

    @property
    def vmax_mm_s(self) -> tuple[float, float]:
        return self._get(110) / 60.0, self._get(111) / 60.0

    @property
    def amax_mm_s2(self) -> tuple[float, float]:
        return self._get(120), self._get(121)

    @property
    def travel_mm(self) -> tuple[float, float]:
        return self._get(130), self._get(131)

    @property
    def soft_limits(self) -> bool:
        return self._get(20) != 0

    @property
    def hard_limits(self) -> bool:
        return self.values.get(21, 0) != 0

    @property
    def homing(self) -> bool:
        return self._get(22) != 0

    @property
    def homing_dir_mask(self) -> int:
        return int(self._get(23))

    @property
    def report_inches(self) -> bool:
        return self._get(13) != 0

    @property
    def step_mm(self) -> tuple[float, float] | None:
        """The X and Y step sizes (1/$100, 1/$101), None when `$$` did not give both."""
        sx, sy = self.values.get(100, 0.0), self.values.get(101, 0.0)
        if not (sx > 0 and sy > 0 and math.isfinite(sx) and math.isfinite(sy)):
            return None
        return 1.0 / sx, 1.0 / sy

    @property
    def junction_deviation_mm(self) -> float:
        return float(self.values.get(11, math.nan))

    def describe(self) -> list[tuple[int, float, str, str]]:
        """(number, value, description, unit) for every setting received, in number order."""
        return [
            (n, float(v), *SETTINGS.get(n, ("unknown setting", "")))
            for n, v in sorted(self.values.items())
        ]


def machine_envelope_mm(
    settings: MachineSettings, force_origin: bool
) -> tuple[float, float, float, float]:
    """The (x0, y0, x1, y1) machine-coordinate box GRBL's soft limits allow.

    Without HOMING_FORCE_SET_ORIGIN (build option `Z`), GRBL keeps machine positions in
    [-travel, 0]; with it, an axis homed towards negative ($23 bit set) lives in [0, travel].
    """
    tx, ty = settings.travel_mm
    box = []
    for axis, t in ((0, tx), (1, ty)):
        if force_origin and settings.homing_dir_mask & (1 << axis):
            box.append((0.0, t))
        else:
            box.append((-t, 0.0))
    return box[0][0], box[1][0], box[0][1], box[1][1]


def supported_version(version: str) -> bool:
    """GRBL 1.1 with any feature letter (1.1f, 1.1h ...): the interface this driver speaks."""
    return re.fullmatch(r"1\.1[a-z]?", version) is not None
