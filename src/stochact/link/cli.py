"""`stochact teleop`, `car-sim`, `drive` and `car-pair`, registered on the main CLI by `register(app)`.

User errors (unknown task or input, busy port, unreachable car, bad checkpoint) end in one line on
stderr and exit status 1, never a traceback.
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path
from typing import Optional

import gymnasium
import typer

from stochact.cli_errors import one_line_errors
from stochact.link import LinkError, check_positive, format_address
from stochact.link.auth import BOARD_KEY_FILE, DEFAULT_KEY_PATH, CarKey, generate_key, key_path, load_key, write_key
from stochact.teleop import DisplayError, InputError

# What a user can cause and fix; anything else is a bug and keeps its traceback.
_ERRORS = (LinkError, InputError, DisplayError)
"""This family's own user errors, beside `stochact.cli_errors.USER_ERRORS`."""


KEY_OPTION = typer.Option(
    None, "--key", help=f"The car's pairing key file from `stochact car-pair` (default {DEFAULT_KEY_PATH}).")
INSECURE_OPTION = typer.Option(
    False, "--insecure", help="Bench tests only: the old unauthenticated protocol, which anyone nearby can drive.")


def _car_key(key: Optional[Path], insecure: bool) -> CarKey | None:
    """The pairing key to speak with, or None (loudly) for the unauthenticated protocol."""
    if insecure:
        if key is not None:
            raise ValueError("--insecure and --key exclude each other")
        typer.echo("warning: --insecure: no authentication, anyone on this network can drive the car", err=True)
        return None
    return load_key(key_path(key))


ARM_PREFIX = "dobot:"
"""A teleop target or `drive --arm` naming a real arm: dobot:PORT (docs/real-arm.md)."""
CAMERA_OPTION = typer.Option(
    None, "--camera", help="The real arm's overhead camera: a device index (0), a video file or a stream URL.")
CALIBRATION_OPTION = typer.Option(
    None, "--calibration", help="The real arm's crop and workspace box, from `stochact arm-calibrate`.")
STEP_MM_OPTION = typer.Option(10.0, "--step-mm", help="The real arm's tool displacement per move action, mm.")


def _arm_options(calibration: Optional[Path], step_mm: float) -> dict:
    check_positive("--step-mm", step_mm)
    return {"step_mm": step_mm, **({"calibration": str(calibration)} if calibration is not None else {})}


def teleop(
    task: str = typer.Argument(
        ..., help="Task id, e.g. stochact/DriveStraight-v0 or stochact/Reach-v0; or a real arm, dobot:/dev/ttyUSB0."),
    out: Path = typer.Option(..., "--out", help="HDF5 file to write (same layout as `stochact collect`)."),
    input: str = typer.Option("gamepad", "--input", help="gamepad or keyboard (mappings: docs/teleop.md)."),
    car: Optional[str] = typer.Option(None, "--car", help="HOST:PORT: drive this car over the UDP link (car tasks)."),
    camera: Optional[str] = CAMERA_OPTION,
    calibration: Optional[Path] = CALIBRATION_OPTION,
    step_mm: float = STEP_MM_OPTION,
    seed: int = typer.Option(0, help="Reset seed of the first episode; episode k uses seed + k."),
    episodes: Optional[int] = typer.Option(None, help="Stop after this many saved episodes."),
    key: Optional[Path] = KEY_OPTION,
    insecure: bool = INSECURE_OPTION,
) -> None:
    """Record your own demonstrations: a window shows the task, you drive it at 5 Hz."""
    with one_line_errors(also=_ERRORS, interrupted="stopped"):
        import stochact  # noqa: F401  (registers the tasks)
        from stochact.data.hdf5 import DemoWriter
        from stochact.teleop.inputs import make_input
        from stochact.teleop.session import TeleopConfig, TeleopSession
        from stochact.teleop.window import open_display, prepare_display

        prepare_display()  # before MuJoCo loads: it picks its GL backend once
        open_display()  # no window, no session: say so now rather than run one nobody can see
        real_arm = task.startswith(ARM_PREFIX)
        # A real car or arm paces itself (the link's replies, the arm's moves); a simulated task needs the clock.
        config = TeleopConfig(seed=seed, realtime=car is None and not real_arm, max_episodes=episodes)
        env_name, env_kwargs = task, {}
        with contextlib.ExitStack() as stack:  # closes the file first, then the car (motors off), then input
            source = make_input(input)  # before any file is touched: a bad device leaves nothing behind
            stack.callback(source.close)
            if car is not None:
                from stochact.link.remote_env import RemoteCarEnv

                env = RemoteCarEnv(car, _car_key(key, insecure), task=task, render_mode="rgb_array")
                stack.callback(env.close)
                env.client.connect()  # fail now, naming the address, not when the first episode starts
            elif real_arm:
                from stochact.robots.env import make_arm_env

                env = make_arm_env(task, camera, render_mode="rgb_array", **_arm_options(calibration, step_mm))
                stack.callback(env.close)
                # The file names the env without its port and camera: replaying it must not reach for the arm.
                env_name, env_kwargs = "stochact/DobotReal-v0", {"step_mm": step_mm}
            else:
                if task not in gymnasium.registry:
                    known = ", ".join(k for k in gymnasium.registry if k.startswith("stochact/"))
                    raise ValueError(f"unknown task {task!r}; known tasks: {known}")
                env = gymnasium.make(task, render_mode="rgb_array")
                stack.callback(env.close)
            writer = stack.enter_context(DemoWriter(
                out, env_name, env_kwargs, source="human", observation_space=env.observation_space,
                action_space=env.action_space,
            ))
            session = TeleopSession(env, source, writer, config)
            try:
                session.run()
            finally:
                typer.echo(f"{session.recorder.saved} episode(s) saved to {out}")


def car_sim(
    task: str = typer.Option("stochact/DriveStraight-v0", help="Car task to simulate."),
    listen: str = typer.Option("127.0.0.1:4210", help="HOST:PORT to listen on (loopback unless told otherwise)."),
    seed: int = typer.Option(0, help="Seed of the first episode."),
    time_scale: float = typer.Option(1.0, help="Simulated seconds per wall-clock second (1 = real time; finite, > 0)."),
    duration: Optional[float] = typer.Option(None, help="Stop after this many wall-clock seconds (finite, > 0)."),
    window: bool = typer.Option(False, help="Show the car from above, for the person teleoperating it."),
    key: Optional[Path] = KEY_OPTION,
    insecure: bool = INSECURE_OPTION,
) -> None:
    """Run the simulated car behind the UDP protocol (docs/car-protocol.md), in real time."""
    with one_line_errors(also=_ERRORS, interrupted="stopped"):
        from stochact.link.car_server import CarSimConfig, CarSimServer
        from stochact.teleop.window import CarSimWindow

        check_positive("--time-scale", time_scale)
        if duration is not None:
            check_positive("--duration", duration)
        config = CarSimConfig(task=task, listen=listen, seed=seed, time_scale=time_scale, render=window)
        with CarSimServer(config, _car_key(key, insecure)) as server, contextlib.ExitStack() as stack:
            show = stack.enter_context(CarSimWindow(task)) if window else None
            typer.echo(f"car-sim: {task} on {format_address(server.address)} (Ctrl-C to stop)")
            sys.stdout.flush()
            try:
                server.start()
                end = None if duration is None else time.monotonic() + duration
                reported = 0
                while server.running and (end is None or time.monotonic() < end):
                    if show is None:
                        time.sleep(0.05)
                    elif not show(server.frame()):
                        break
                    for episode in server.episodes[reported:]:
                        outcome = "success" if episode.success else episode.failure or "time up"
                        typer.echo(f"episode {reported + 1}: {outcome} after {episode.steps} steps")
                        reported += 1
            finally:
                counters = " ".join(f"{k}={v}" for k, v in server.counters.items())
                typer.echo(f"counters: {counters}")


def drive_command(
    checkpoint: Path = typer.Argument(..., help="Checkpoint folder written by `stochact train`."),
    car: Optional[str] = typer.Option(None, "--car", help="HOST:PORT of the car (or of `stochact car-sim`)."),
    arm: Optional[str] = typer.Option(
        None, "--arm", help="An arm instead: dobot:/dev/ttyUSB0, or mujoco:stochact/Reach-v0 for the simulated one."),
    camera: Optional[str] = CAMERA_OPTION,
    calibration: Optional[Path] = CALIBRATION_OPTION,
    step_mm: float = STEP_MM_OPTION,
    steps: Optional[int] = typer.Option(None, min=1, help="Control steps to run (default: until Ctrl-C)."),
    task: str = typer.Option("stochact/DriveStraight-v0", help="Car task whose spaces and rate the car uses."),
    time_scale: float = typer.Option(1.0, help="Match a car-sim run faster than real time (finite, > 0)."),
    key: Optional[Path] = KEY_OPTION,
    insecure: bool = INSECURE_OPTION,
) -> None:
    """Drive a car over the UDP link, or an arm, with a trained policy at 5 Hz."""
    with one_line_errors(also=_ERRORS, interrupted="stopped"):
        if (car is None) == (arm is None):
            raise ValueError("drive needs exactly one of --car HOST:PORT and --arm dobot:PORT")
        if arm is not None:
            _drive_arm(checkpoint, arm, camera, calibration, step_mm, steps)
            return
        import stochact
        from stochact.link.drive import drive
        from stochact.link.remote_env import RemoteCarEnv

        check_positive("--time-scale", time_scale)
        policy = stochact.load_policy(checkpoint)
        env = RemoteCarEnv(car, _car_key(key, insecure), task=task, time_scale=time_scale)
        def progress(step: int, obs, action) -> None:
            if step % 25 == 0:  # every 5 s at 5 Hz
                bits = "".join(str(int(b)) for b in obs)
                typer.echo(f"step {step}: sensors {bits}  PWM {action[0]:.2f} {action[1]:.2f}")

        try:
            report = drive(policy, env, steps, on_step=progress)
        finally:
            env.close()
        link = " ".join(f"{k}={v}" for k, v in report.link.items())
        typer.echo(f"drove {report.steps} steps; watchdog stops {report.watchdog_stops}; link {link}")


def _drive_arm(checkpoint: Path, arm: str, camera: Optional[str], calibration: Optional[Path], step_mm: float,
               steps: Optional[int]) -> None:
    from stochact.robots.drive import drive_arm

    if calibration is not None and not arm.startswith(ARM_PREFIX):
        raise ValueError("--calibration is for a real arm (dobot:PORT); the simulated arm has its own camera")

    def progress(step: int, obs, action) -> None:
        if step % 25 == 0:  # every 5 s at 5 Hz
            typer.echo(f"step {step}: tool at {[round(1000 * float(v), 1) for v in obs['ee_pos']]} mm")

    report = drive_arm(checkpoint, arm, camera, steps=steps, env_options=_arm_options(calibration, step_mm),
                       on_step=progress)
    outcome = "" if report.success is None else f"; {'success' if report.success else 'no success'}"
    typer.echo(f"drove {report.steps} steps; tool at {[round(v, 1) for v in report.final_position_mm]} mm; "
               f"watchdog stops {report.watchdog_stops}{outcome}")


def car_pair(
    key: Optional[Path] = typer.Option(None, "--key", help=f"Where to write the key (default {DEFAULT_KEY_PATH})."),
    force: bool = typer.Option(False, "--force", help="Replace an existing key (unpairs every car that has it)."),
) -> None:
    """Make a new pairing key for a car; copy it to the car by cable, never over the air."""
    with one_line_errors(also=_ERRORS, interrupted="stopped"):
        path = write_key(key_path(key), generate_key(), overwrite=force)
        typer.echo(f"car key written to {path} (readable by you only); install it on the car with")
        typer.echo(f"  mpremote cp {path} :{BOARD_KEY_FILE}")


def register(app: typer.Typer) -> None:
    """Add `teleop`, `car-sim`, `drive` and `car-pair` to the main `stochact` app."""
    app.command("teleop")(teleop)
    app.command("car-sim")(car_sim)
    app.command("drive")(drive_command)
    app.command("car-pair")(car_pair)

