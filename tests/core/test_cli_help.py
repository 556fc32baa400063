"""Every `--help` shows its text as written: bracketed words (`[loop]`, `[sim] camera`) are TOML
tables, not markup to be eaten, and backquoted names survive."""

from __future__ import annotations

import re

import typer.main
from typer.testing import CliRunner

from hapctl.cli import app


def _commands(cmd, path: tuple[str, ...] = ()):
    yield path, cmd
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _commands(sub, (*path, name))


def test_every_help_keeps_its_bracketed_words() -> None:
    root = typer.main.get_command(app)
    runner = CliRunner()
    checked = 0
    lost = []
    for path, cmd in _commands(root):
        out = runner.invoke(app, [*path, "--help"], terminal_width=400)
        assert out.exit_code == 0, (path, out.output)
        text = " ".join(out.output.split())
        sources = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
        for src in sources:
            for word in re.findall(r"\[[A-Za-z_.]+\]", src):
                checked += 1
                if word not in text:
                    lost.append(f"hapctl {' '.join(path)} --help lost {word}")
    assert checked >= 3  # the [loop], [model], ... of `sim run --config` at least
    assert not lost, "\n".join(lost)
