"""The car's firmware under the real MicroPython, not just CPython.

`mpy-cross` (MicroPython's compiler, `pip install mpy-cross`) must compile it, and every scenario of the CPython
firmware tests (test_link_protocol.py) is replayed under MicroPython's WebAssembly port in Node (`run.mjs`,
installed by `npm ci --prefix tests/link/micropython`): the CPython run records what the firmware was given
(datagrams, clock readings, sensor bits, random nonces) and what it did (motor duties, datagrams sent, lines
printed, verdicts, counters), and MicroPython, given the same, must do exactly the same.
"""

from __future__ import annotations

import binascii
import builtins
import importlib.util
import inspect
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from stochact.link.firmware import main as fw
from tests.link import test_link_protocol as scenarios

HARNESS = Path(__file__).parent / "micropython"
WASM_PACKAGE = HARNESS / "node_modules" / "@micropython" / "micropython-webassembly-pyscript"
FIRMWARE = Path(fw.__file__)


def mpy_cross() -> list[str] | None:
    if shutil.which("mpy-cross"):
        return ["mpy-cross"]
    return [sys.executable, "-m", "mpy_cross"] if importlib.util.find_spec("mpy_cross") else None


needs_mpy_cross = pytest.mark.skipif(mpy_cross() is None, reason="needs mpy-cross: pip install mpy-cross")
needs_micropython = pytest.mark.skipif(
    shutil.which("node") is None or not WASM_PACKAGE.is_dir(),
    reason="needs node and MicroPython's WebAssembly port: npm ci --prefix tests/link/micropython",
)


@needs_mpy_cross
def test_mpy_cross_compiles_the_firmware(tmp_path):
    result = subprocess.run([*mpy_cross(), "-o", str(tmp_path / "main.mpy"), str(FIRMWARE)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "main.mpy").read_bytes()[:1] == b"M"  # the .mpy header


def hexed(data: bytes) -> str:
    return binascii.hexlify(data).decode()


def traced_car_link(links: list[dict]):
    """A CarLink class that appends to `links` a trace of each instance, for a replay under MicroPython."""

    class TracedCarLink(fw.CarLink):
        def __init__(self, sock, key, left_pwm, right_pwm, read_sensors, ticks_ms, ticks_diff=None,
                     watchdog_ms=fw.WATCHDOG_MS, random_bytes=None):
            assert ticks_diff is None, "the replay uses the firmware's own ticks_diff"
            inputs = {"recv": [], "ticks": [], "sensors": [], "random": []}
            self.trace = {"key": None if key is None else hexed(key), "watchdog_ms": watchdog_ms, "calls": [],
                          "inputs": inputs, "outputs": []}
            self.depth = 0
            links.append(self.trace)
            outputs = self.trace["outputs"]

            def recorded(kind, function, encode=lambda value: value):
                def call(*args):
                    value = function(*args)
                    inputs[kind].append(encode(value))
                    return value
                return call

            super().__init__(
                TracedSocket(sock, inputs["recv"], outputs), key, TracedMotor(left_pwm, "left", outputs),
                TracedMotor(right_pwm, "right", outputs), recorded("sensors", read_sensors),
                recorded("ticks", ticks_ms), watchdog_ms=watchdog_ms,
                random_bytes=recorded("random", random_bytes or fw.os.urandom, hexed),
            )
            self.trace["counters"] = self.counters  # the live dict: final values when the trace is written

        def outer(self, call, method, *args):
            """Record calls from outside the firmware (not `poll`'s own `handle`), and what they return."""
            if self.depth == 0:
                self.trace["calls"].append(call)
            self.depth += 1
            try:
                value = method(*args)
            finally:
                self.depth -= 1
            if self.depth == 0:
                self.trace["outputs"].append(["returned", value])
            return value

        def poll(self, timeout_ms):
            return self.outer(["poll", timeout_ms], super().poll, timeout_ms)

        def handle(self, data, addr):
            return self.outer(["handle", hexed(data), list(addr or ())], super().handle, data, addr)

        def check_watchdog(self):
            return self.outer(["check_watchdog"], super().check_watchdog)

    return TracedCarLink


class TracedSocket:
    def __init__(self, sock, received, outputs):
        self.sock, self.received, self.outputs = sock, received, outputs

    def __getattr__(self, name):
        return getattr(self.sock, name)

    def recvfrom(self, size):
        try:
            data, addr = self.sock.recvfrom(size)
        except OSError:
            self.received.append(None)
            raise
        self.received.append([hexed(data), list(addr)])
        return data, addr

    def sendto(self, data, addr):
        self.outputs.append(["send", hexed(data)])
        return self.sock.sendto(data, addr)


class TracedMotor:
    def __init__(self, pwm, side, outputs):
        self.pwm, self.side, self.outputs = pwm, side, outputs

    def __getattr__(self, name):
        return getattr(self.pwm, name)

    def duty(self, value):
        self.outputs.append(["duty", self.side, value])
        self.pwm.duty(value)


def car():
    sock, clock = scenarios.FakeSocket(), scenarios.FakeClock()
    return fw.CarLink(sock, None, scenarios.FakePWM(), scenarios.FakePWM(), lambda: 0b00011000, clock), sock, clock


def secure_car():
    key, sock, clock = scenarios.generate_key(), scenarios.FakeSocket(), scenarios.FakeClock()
    link = fw.CarLink(sock, key.secret, scenarios.FakePWM(), scenarios.FakePWM(), lambda: 0b00011000, clock)
    return link, sock, clock, key


SCENARIOS = {
    "test_firmware_uses_newest_and_replies_in_host_format": car,
    "test_firmware_drops_junk_without_crashing": car,
    "test_firmware_watchdog_stops_and_reopens_the_window": car,
    "test_firmware_flags_a_watchdog_stop_once": car,
    "test_sealed_commands_move_the_car_and_replies_verify": secure_car,
    "test_forged_and_bit_flipped_commands_are_dropped": secure_car,
    "test_a_rebooted_car_refuses_the_captured_session": secure_car,
    "test_a_rebooted_driver_takes_over_and_its_old_session_is_dead": secure_car,
    "test_the_watchdog_does_not_reopen_a_sessions_window": secure_car,
    "test_a_paired_car_refuses_version_1_and_says_why_once": secure_car,
    "test_a_forged_hello_gets_no_welcome": secure_car,
    "test_a_replayed_hello_never_disturbs_the_session_in_control": secure_car,
    "test_the_answer_is_sealed_over_both_nonces": secure_car,
    "test_hellos_are_rate_limited_per_source_and_in_all": secure_car,
    "test_unanswered_challenges_are_bounded": secure_car,
    "test_paired_firmware_drops_junk_without_crashing": secure_car,
    "test_driver_side_drops_replies_of_other_sessions_and_keys": None,
}


def test_every_firmware_scenario_is_replayed():
    """A scenario added to test_link_protocol.py that drives a CarLink must be replayed here too."""
    driving = {
        name for name, test in vars(scenarios).items()
        if name.startswith("test_") and callable(test)
        and ({"car", "secure_car"} & set(inspect.signature(test).parameters) or "fw.CarLink(" in inspect.getsource(test))
    }
    assert driving == set(SCENARIOS)


@needs_micropython
@pytest.mark.parametrize("name", SCENARIOS)
def test_micropython_runs_the_scenario_as_cpython_does(name, tmp_path, monkeypatch, capsys):
    links: list[dict] = []
    monkeypatch.setattr(fw, "CarLink", traced_car_link(links))

    def print_and_record(*args):
        links[-1]["outputs"].append(["print", " ".join(str(a) for a in args)])
        builtins.print(*args)

    monkeypatch.setattr(fw, "print", print_and_record, raising=False)
    scenario = getattr(scenarios, name)
    make = SCENARIOS[name]
    args = [] if make is None else [make()]
    if "capsys" in inspect.signature(scenario).parameters:
        args.append(capsys)
    scenario(*args)  # under CPython, with its own assertions
    monkeypatch.undo()
    (tmp_path / "trace.json").write_text(json.dumps(links))
    firmware = tmp_path / "firmware.mpy"
    compiler = mpy_cross()
    if compiler is None:
        firmware = tmp_path / "firmware.py"
        shutil.copy(FIRMWARE, firmware)
    else:
        subprocess.run([*compiler, "-o", str(firmware), str(FIRMWARE)], check=True, timeout=60)
    result = subprocess.run(
        ["node", str(HARNESS / "run.mjs"), str(HARNESS / "replay.py"), str(firmware), str(tmp_path / "trace.json")],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    replayed = json.loads(result.stdout.splitlines()[-1])
    assert len(replayed) == len(links)
    for link, run in zip(links, replayed):
        assert run["outputs"] == link["outputs"] and run["counters"] == link["counters"]
        assert run["left"] == []  # MicroPython asked for exactly what CPython was given
