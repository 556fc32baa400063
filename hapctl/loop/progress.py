"""Live progress of a run: a rich table on a terminal, one log line per episode elsewhere."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import IO, Any


@dataclass
class ProgressState:
    strategy: str = ""
    episode: int = 0
    path_mm: float = 0.0
    budget_mm: float = 0.0
    samples: int = 0
    train_loss: float = float("nan")
    test_mse: float = float("nan")
    plan_s: float = float("nan")
    phase: str = "starting"


class Progress:
    """Shows a `ProgressState`. Live (rich) when `stream` is a terminal, quiet otherwise.

    `quiet=True` silences it altogether (`--json` runs keep stdout for the summary line)."""

    def __init__(self, stream: IO[str] | None = None, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.live_mode = (not quiet) and self.stream.isatty()
        self.state = ProgressState()
        self._live: Any = None

    def __enter__(self) -> Progress:
        if self.live_mode:
            from rich.console import Console
            from rich.live import Live

            self._live = Live(self._render(), console=Console(file=self.stream),
                              refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.update(self._render())
            self._live.__exit__(None, None, None)
            self._live = None

    def update(self, **fields: Any) -> None:
        for key, value in fields.items():
            setattr(self.state, key, value)
        if self._live is not None:
            self._live.update(self._render())

    def episode_done(self, line: str) -> None:
        """One line per completed episode: printed when not live (logs, CI), kept quiet when live."""
        if not self.quiet and not self.live_mode:
            print(line, file=self.stream, flush=True)

    def _render(self) -> Any:
        from rich.table import Table

        s = self.state
        table = Table(show_header=True, header_style="bold", title=f"hapctl · {s.strategy}")
        for name in ("episode", "path (m)", "samples", "train loss", "test MSE", "plan (s)", "phase"):
            table.add_column(name, justify="right")
        frac = f"{s.path_mm / 1000:.2f} / {s.budget_mm / 1000:.2f}"
        table.add_row(str(s.episode), frac, str(s.samples), f"{s.train_loss:.4g}",
                      f"{s.test_mse:.4g}", f"{s.plan_s:.2f}", s.phase)
        return table
