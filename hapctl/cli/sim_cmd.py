"""`hapctl sim ...`: run a simulated exploration, serve a virtual rig."""

from __future__ import annotations

import typer

app = typer.Typer(help="Simulator: run a simulated exploration, serve a virtual rig.", no_args_is_help=True)


@app.command("serve")
def serve(
    scene: str = typer.Option(..., "--scene", help="Built-in scene name or a scene file (.yaml/.png)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the World's noise and of the faults."),
    fault: list[str] = typer.Option([], "--fault", help="DEVICE.KIND=VALUE, repeatable; e.g. biotac.crc=0.01, gantry.drop_reply=0.05, gantry.alarm=1@10, gantry.disconnect=5:2 (docs/virtual-rig.md)."),
    camera: bool = typer.Option(True, "--camera/--no-camera", help="Render and serve 30 Hz camera frames."),
    homing_lock: bool = typer.Option(True, "--homing-lock/--no-homing-lock", help="Power up in Alarm until $H or $X, as GRBL with homing enabled."),
    machine_origin: str = typer.Option("workspace", "--machine-origin", help="'workspace': MPos zero at the workspace corner, G54 makes WPos the scene frame (as a homed X-Carve); 'scene': MPos is the scene frame."),
    biotac_extras: bool = typer.Option(False, "--biotac-extras", help="The bridge also sends pdc, tac, tdc."),
    boot_s: float = typer.Option(0.5, "--boot-s", help="Port open (DTR reset) to GRBL banner, seconds."),
    camera_port: int = typer.Option(0, "--camera-port", help="TCP port of the camera stream (0: any free port)."),
    control_port: int = typer.Option(0, "--control-port", help="TCP port of the control interface (0: any; -1: none)."),
) -> None:
    """Serve a virtual rig: GRBL gantry and BioTac bridge on pseudo-terminals, camera on TCP.

    Prints one JSON line with the endpoints ({"gantry", "biotac", "camera", "control"}) once
    all are ready, then runs in real time until SIGINT or SIGTERM.
    """
    import logging

    from hapctl.cli.common import print_json
    from hapctl.errors import ConfigError

    try:
        from sim.materials import SimConfigError
        from sim.serve import ServeConfig, ServeError, parse_fault, run

        config = ServeConfig(
            scene=scene, seed=seed, faults=tuple(parse_fault(f) for f in fault), camera=camera,
            homing_lock=homing_lock, machine_origin=machine_origin, biotac_extras=biotac_extras, boot_s=boot_s,
            camera_port=camera_port, control_port=control_port,
        )
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from exc
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        run(config, on_ready=print_json, on_event=print_json)
    except (ServeError, SimConfigError) as exc:
        raise ConfigError(str(exc)) from exc
    except OSError as exc:
        raise ConfigError(f"cannot serve the virtual rig: {exc}") from exc
