"""The GRBL driver in its own process, so that the host's work cannot starve it.

`Grbl`'s reader, poller and streamer are threads: in one interpreter with a training loop they
wait for the GIL, status reports are stamped late and the jog stream falls behind (measured on
the virtual rig in `hapctl rig run`: status gaps of 0.23 s, 3.5 mm rms of tracking error where
the driver alone gets 0.3 mm). `GrblProcess.open(port, config)` runs a `Grbl` in a child process
(multiprocessing, spawn) and forwards every call over a pipe: methods by name, the properties in
`PROPERTIES` as reads. Results and records are pickled (host times are CLOCK_MONOTONIC, shared
by the processes on Linux); the driver's exceptions arrive with their type and fields.

If the parent goes away (the pipe closes), the child stops the machine (jog cancel until rest)
and closes the port. A child that dies is a GrblDisconnected.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
from typing import Any

from rig.grbl import errors as E

log = logging.getLogger(__name__)

PROPERTIES = frozenset({
    "limits", "state", "firmware", "envelope_mm", "fault", "settings", "position_known",
    "tracking_history", "last_status", "last_tracking", "build_options", "build_version",
    "n_bad_status", "n_lost_ok", "n_garbage_lines", "alarm_on_connect", "envelope_source",
    "config", "port_name",
})


def _pack_exc(exc: BaseException) -> tuple[str, str, tuple[Any, ...], dict[str, Any]]:
    state = {k: v for k, v in vars(exc).items() if not k.startswith("__")}
    return type(exc).__module__, type(exc).__name__, exc.args, state


def _unpack_exc(module: str, name: str, args: tuple[Any, ...], state: dict[str, Any]) -> BaseException:
    cls: Any = getattr(E, name, None) if module == E.__name__ else None
    if cls is None:
        import builtins

        cls = getattr(builtins, name, None)
    if not (isinstance(cls, type) and issubclass(cls, BaseException)):
        return E.GrblFault(f"{name}: {args[0] if args else ''}")
    try:  # without __init__: a fault's args are its message, not its constructor's arguments
        exc = cls.__new__(cls)
    except TypeError:  # a second base with its own layout (OSError: GrblTimeout, GrblDisconnected)
        exc = cls(*args)
    exc.args = args
    try:
        vars(exc).update(state)
    except TypeError:
        pass
    return exc


class _ForwardLogs(logging.Handler):
    """In the child: every log record goes to the parent, which logs it under the same name."""

    def __init__(self, queue: Any) -> None:
        super().__init__(logging.INFO)
        self.queue = queue

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait((record.name, record.levelno, record.getMessage()))
        except Exception:
            pass


def _relay_logs(queue: Any) -> None:
    """In the parent: re-log the child's records until the child's sentinel (None)."""
    while True:
        try:
            item = queue.get()
        except (EOFError, OSError):
            return
        if item is None:
            return
        name, level, message = item
        logging.getLogger(name).log(level, "%s", message)


def _child(conn: Any, port: str, config: Any, baudrate: int, logs: Any) -> None:
    root = logging.getLogger()
    root.handlers[:] = [_ForwardLogs(logs)]
    root.setLevel(logging.INFO)
    try:
        _serve(conn, port, config, baudrate)
    finally:
        logs.put(None)


def _result(value: Any) -> tuple[str, Any]:
    # an exception as a value (the latched fault) travels as its type and fields
    if isinstance(value, BaseException):
        return "exc", _pack_exc(value)
    return "ok", value


def _serve(conn: Any, port: str, config: Any, baudrate: int) -> None:
    from rig.grbl.device import Grbl

    try:
        g = Grbl.open(port, config, baudrate=baudrate)
    except BaseException as exc:
        conn.send(("err", _pack_exc(exc)))
        conn.close()
        return
    conn.send(("ok", None))
    try:
        while True:
            try:
                kind, name, args, kwargs = conn.recv()
            except (EOFError, OSError):  # the parent is gone: stop the machine and close
                try:
                    g.stop()
                finally:
                    g.close()
                return
            try:
                if kind == "get":
                    result = getattr(g, name)
                else:
                    result = getattr(g, name)(*args, **kwargs)
                conn.send(_result(result))
            except BaseException as exc:
                conn.send(("err", _pack_exc(exc)))
            if kind == "call" and name == "close":
                return
    finally:
        conn.close()


class GrblProcess:
    """A `Grbl` in a child process; the same methods and properties (see the module docstring)."""

    def __init__(self, proc: Any, conn: Any, port: str) -> None:
        self._proc = proc
        self._conn = conn
        self._lock = threading.Lock()
        self._closed = False
        self.port_name = port

    @classmethod
    def open(cls, port: str, config: Any = None, baudrate: int = 115200) -> GrblProcess:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        logs = ctx.Queue()
        proc = ctx.Process(target=_child, args=(child, port, config, baudrate, logs),
                           name="grbl-driver", daemon=True)
        proc.start()
        child.close()
        threading.Thread(target=_relay_logs, args=(logs,), name="grbl-driver-logs", daemon=True).start()
        self = cls(proc, parent, port)
        self._reply()  # connected, or the driver's error
        return self

    def _reply(self) -> Any:
        try:
            status, value = self._conn.recv()
        except (EOFError, OSError):
            self._closed = True
            raise E.GrblDisconnected(f"{self.port_name}: the GRBL driver process ended "
                                     f"(exit code {self._proc.exitcode})") from None
        if status == "err":
            raise _unpack_exc(*value)
        if status == "exc":
            return _unpack_exc(*value)
        return value

    def _rpc(self, kind: str, name: str, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            if self._closed:
                raise E.GrblDisconnected(f"{self.port_name}: the GRBL driver process is closed")
            try:
                self._conn.send((kind, name, args, kwargs))
            except (BrokenPipeError, OSError):
                self._closed = True
                raise E.GrblDisconnected(f"{self.port_name}: the GRBL driver process ended") from None
            return self._reply()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        if name in PROPERTIES:
            return self._rpc("get", name)
        return lambda *args, **kwargs: self._rpc("call", name, *args, **kwargs)

    @property
    def fault(self) -> Any:
        if self._closed:
            return None
        return self._rpc("get", "fault")

    def close(self) -> None:
        if not self._closed:
            try:
                self._rpc("call", "close")
            except E.GrblDisconnected:
                pass
            self._closed = True
        self._conn.close()
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()

    def __enter__(self) -> GrblProcess:
        return self

    def __exit__(self, *exc: Any) -> None:
        try:
            if self._closed is False and self.fault is None:
                self.stop()
        finally:
            self.close()
