"""The link end to end on loopback: the simulated car, its firmware, the client, and injected faults."""

import math
import socket
import subprocess
import sys
import textwrap
import time

import pytest

import stochact
from stochact.link import LinkError, format_address
from stochact.link.auth import load_key
from stochact.link.car_server import CarSimConfig, CarSimServer
from stochact.link.client import CarClient
from stochact.link.faults import FaultConfig, FaultProxy
from stochact.link.remote_env import RemoteCarEnv


def drive_with_expert(server: CarSimServer, client: CarClient, timeout: float) -> None:
    """The person watching the car (the task's demonstrator, reading the simulator) drives over the link."""
    expert = stochact.make_expert(server.env, seed=3)
    expert.reset()
    period = server.step_s / server.config.time_scale  # the task's 5 Hz, in wall-clock time
    deadline = time.monotonic() + timeout
    while not server.episodes and time.monotonic() < deadline:
        with server.lock:
            left, right = expert.act()
        client.send(float(left), float(right))
        client.poll()
        time.sleep(period)


@pytest.mark.parametrize("attacks", [False, True], ids=["faults", "faults+attacks"])
def test_scripted_driver_completes_drive_straight_through_faults(key, attacks):
    config = CarSimConfig(listen="127.0.0.1:0", time_scale=4.0, seed=0)
    forgeries = dict(forge=0.1, bitflip=0.1, replay=0.1) if attacks else {}
    faults = FaultConfig(loss=0.3, reorder=0.2, duplicate=0.15, garbage=0.15, **forgeries)
    with (CarSimServer(config, key) as server,
          FaultProxy(format_address(server.address), config=faults, seed=1) as proxy):
        server.start(), proxy.start()
        with CarClient(format_address(proxy.address), key) as client:
            client.connect()
            drive_with_expert(server, client, timeout=20.0)
            car, link = server.counters, proxy.counters
            driver = client.counters
    assert server.episodes, f"no episode finished; car counters {car}"
    episode = server.episodes[0]
    assert episode.success, f"episode failed ({episode.failure}) after {episode.steps} steps; car {car}"
    # The proxy did what it was asked, and the car saw and dropped each kind of damage.
    sent = link["to_car/in"]
    assert abs(link["to_car/lost"] / sent - faults.loss) < 3 * math.sqrt(faults.loss * (1 - faults.loss) / sent), link
    assert link["to_car/reordered"] > 0 and link["to_car/duplicated"] > 0 and link["to_car/garbage"] > 0
    assert car["duplicate"] > 0 and car["stale"] > 0
    junk = car["bad_mac"] + car["malformed"] + car["oversized"] + car["replay"] + car["unauthenticated"]
    injected = sum(link[f"to_car/{name}"] for name in ("garbage", "forged", "bitflipped"))
    assert junk >= injected > 0  # a flipped or replayed Hello may also land in `busy` or `duplicate`
    assert car["accepted"] <= driver["sent"]  # nothing but the driver's own commands moved the car
    if attacks:
        assert link["to_car/forged"] > 0 and link["to_car/bitflipped"] > 0 and link["to_car/replayed"] > 0
    # The driver's side filters the car's damaged replies the same way.
    assert driver["accepted"] > 0 and driver["bad_mac"] + driver["malformed"] + driver["oversized"] > 0


def test_motors_stop_within_half_a_second_of_the_driver_dying(key_file):
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0"), load_key(key_file)) as server:
        server.start()
        driver = textwrap.dedent(f"""
            import time
            from pathlib import Path
            from stochact.link.auth import load_key
            from stochact.link.client import CarClient
            client = CarClient("{format_address(server.address)}", load_key(Path({str(key_file)!r})))
            while True:
                client.send(0.6, 0.6)
                time.sleep(0.2)  # 5 Hz, as in the paper
                client.poll()  # the car's Welcome, then its readings
        """)
        proc = subprocess.Popen([sys.executable, "-c", driver])
        try:
            deadline = time.monotonic() + 20
            while server.duties == (0, 0) and time.monotonic() < deadline:
                time.sleep(0.01)
            assert server.duties != (0, 0), "driver never reached the car"
            time.sleep(0.3)
        finally:
            proc.kill()
            killed_at = time.monotonic()
            proc.wait()
        while server.duties != (0, 0) and time.monotonic() < killed_at + 2:
            time.sleep(0.005)
        assert server.duties == (0, 0)
        assert server.left.stopped_at - killed_at <= 0.5
        assert server.counters["watchdog_stops"] >= 1  # the watchdog, not a stop command, stopped it


def test_busy_port_is_a_link_error(key):
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0"), key) as server:
        with pytest.raises(LinkError, match=f"cannot listen on 127.0.0.1:{server.address[1]}"):
            CarSimServer(CarSimConfig(listen=format_address(server.address)), key)


def test_unreachable_car_is_a_link_error(key):
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0"), key) as server:
        port = server.address[1]  # a port that was free a moment ago, and is closed now
    with CarClient(f"127.0.0.1:{port}", key) as client, pytest.raises(LinkError, match="unreachable"):
        client.connect(timeout=0.3)


def test_silent_car_is_a_link_error(key):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        with CarClient(format_address(silent.getsockname()), key) as client:
            with pytest.raises(LinkError, match="no reply within 0.2 s.*paired with this key"):
                client.connect(timeout=0.2)
        assert silent.recv(64)[:2] == b"\x5a\x21"  # the Hellos did go out


def test_unknown_car_task():
    with pytest.raises(LinkError, match="stochact/DriveStraight-v0"):
        CarSimConfig(task="stochact/Reach-v0")


@pytest.mark.parametrize("scale", [4.0, 1e6, 1e300, sys.float_info.max])
def test_the_watchdog_stops_the_car_at_any_time_scale(key, scale):
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0", time_scale=scale), key) as server:
        moves, set_motors = [], server.link.set_motors
        server.link.set_motors = lambda left, right: (moves.append((left, right)), set_motors(left, right))
        server.start()
        with CarClient(format_address(server.address), key) as client:
            client.connect(timeout=10)
            client.send(0.8, 0.8)
            deadline = time.monotonic() + 10
            while (not moves or moves[-1] != (0, 0) or (818, 818) not in moves) and time.monotonic() < deadline:
                time.sleep(0.002)
        stops = server.link.counters["watchdog_stops"]
    assert (818, 818) in moves and moves[-1] == (0, 0) and stops >= 1, (moves[-3:], stops)
    assert server.duties == (0, 0)


@pytest.mark.parametrize("scale", [float("inf"), float("nan"), 0.0, -1.0])
def test_a_time_scale_must_be_finite_and_positive(key, scale):
    with pytest.raises(ValueError, match=f"time_scale must be a finite number > 0, got {scale}"):
        CarSimConfig(listen="127.0.0.1:0", time_scale=scale)
    with pytest.raises(ValueError, match="time_scale must be a finite number > 0"):
        RemoteCarEnv("127.0.0.1:9", key, time_scale=scale)
