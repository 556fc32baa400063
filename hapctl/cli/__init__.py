"""The `hapctl` command line. It only parses options and calls library functions.

Each command group lives in its own module (`hapctl.cli.<group>`); heavy imports (torch,
pybullet, casadi, serial) happen inside the commands so that `hapctl --help` stays fast.
Any `HapctlError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import sys

import typer

from hapctl.cli import (
    bench,
    common,
    config_cmd,
    demo,
    diagnose,
    model_demo,
    plan,
    report,
    rig_cmd,
    scenes,
    sim_cmd,
    study_cmd,
)

app = typer.Typer(
    name="hapctl",
    rich_markup_mode=None,  # help text is plain: "[loop]" names a TOML table, not a style
    help="Active haptic exploration: plan, simulate, deploy and report.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("demo")(demo.demo)
app.command("model-demo")(model_demo.demo)
app.command("plan")(plan.plan)
app.command("report")(report.report)
app.command("study")(study_cmd.study)
app.command("diagnose")(diagnose.diagnose)
app.add_typer(bench.app, name="bench")
app.add_typer(sim_cmd.app, name="sim")
app.add_typer(scenes.app, name="scenes")
app.add_typer(rig_cmd.app, name="rig")
app.add_typer(config_cmd.app, name="config")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    return common.run_app(app, sys.argv[1:] if argv is None else argv)
