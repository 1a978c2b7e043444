"""Someone on the car's network, over loopback: forging, replaying and downgrading must never move the car.

A tap (a FaultProxy with no faults) captures a real session; the attacker then sends from its own
socket. "Moving the car" is any non-zero duty the firmware writes to the simulated motors.
"""

import collections
import socket
import time

import numpy as np
import pytest

from stochact.link import LinkError, format_address
from stochact.link import protocol as p
from stochact.link.auth import generate_key
from stochact.link.car_server import CarSimConfig, CarSimServer
from stochact.link.client import CarClient
from stochact.link.faults import FaultConfig, FaultProxy

SCALE = 4.0
TAP = FaultConfig(loss=0.0, duplicate=0.0, reorder=0.0, garbage=0.0)
OUTCOMES = ("accepted", "sessions", "oversized", "malformed", "checksum", "unauthenticated", "replay",
            "bad_mac", "busy", "duplicate", "stale")


def config() -> CarSimConfig:
    return CarSimConfig(listen="127.0.0.1:0", time_scale=SCALE)


def record_moves(car: CarSimServer) -> list[tuple[int, int]]:
    """Every non-zero duty pair the car's firmware writes from now on."""
    moves, set_motors = [], car.link.set_motors

    def recording(left, right):
        if (left, right) != (0, 0):
            moves.append((left, right))
        set_motors(left, right)

    car.link.set_motors = recording
    return moves


def drive(client: CarClient, duty: float, commands: int) -> None:
    for _ in range(commands):
        client.send(duty, duty)
        time.sleep(0.01)
        client.poll()


def capture_a_session(key, duty: float = 0.8, commands: int = 10) -> list[bytes]:
    """What an eavesdropper records while the real driver drives a car: its Hello, then its commands."""
    with CarSimServer(config(), key) as car, FaultProxy(format_address(car.address), config=TAP) as tap:
        car.start(), tap.start()
        moves = record_moves(car)
        with CarClient(format_address(tap.address), key) as driver:
            driver.connect()
            drive(driver, duty, commands)
        assert moves, "the captured session never moved its car"
        return tap.captured("to_car")


def deliver(attacker: socket.socket, car: CarSimServer, datagrams, burst: int = 250) -> None:
    """Send `datagrams` in bursts small enough for the socket's buffer, waiting until the car has read each."""
    expected = car.link.counters["received"]
    for start in range(0, len(datagrams), burst):
        chunk = datagrams[start:start + burst]
        for data in chunk:
            attacker.send(data)
        expected += len(chunk)
        deadline = time.monotonic() + 5
        while car.link.counters["received"] < expected and time.monotonic() < deadline:
            time.sleep(0.002)
        assert car.link.counters["received"] == expected, "the car missed datagrams on loopback"


def every_datagram_counted(car: CarSimServer) -> bool:
    counters = car.link.counters
    return sum(counters[name] for name in OUTCOMES) == counters["received"]


def attacker_socket(car: CarSimServer) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.connect(car.address)
    sock.settimeout(1.0)
    return sock


def test_ten_thousand_forged_and_replayed_datagrams_move_a_rebooted_car_zero_times(key):
    captured = capture_a_session(key)
    hello, commands = captured[0], [d for d in captured if d[1] == p.KIND_COMMAND_V2]
    assert hello[1] == p.KIND_HELLO and len(commands) >= 10
    with CarSimServer(config(), key) as car, attacker_socket(car) as attacker:  # the car rebooted: same key
        moves = record_moves(car.start())
        # The old Hello still verifies, so the car opens a session for it; its Welcome names the session
        # in clear, but every old command names the session before the reboot, and without the key no
        # command can be sealed in the new one.
        attacker.send(hello)
        live = attacker.recv(64)[p.SESSION_FIELD]
        forger = p.Session(generate_key(), live, hello[p.SESSION_FIELD])
        rng = np.random.default_rng(0)

        def attack(kind: str, i: int) -> bytes:
            old = commands[int(rng.integers(len(commands)))]
            if kind == "replayed":  # as captured
                return old
            if kind == "moved":  # replayed into the live session
                return old[:2] + live + old[p.SESSION_FIELD.stop:]
            if kind == "forged":  # in the live session, sealed with a key of one's own
                return forger.seal_command(p.Command(i, int(rng.integers(1024)), int(rng.integers(1024))))
            if kind == "flipped":  # a captured one with one bit flipped
                bit = int(rng.integers(len(old) * 8))
                return old[:bit // 8] + bytes([old[bit // 8] ^ (1 << bit % 8)]) + old[bit // 8 + 1:]
            if kind == "downgraded":  # the old, unauthenticated format, checksum and all
                return p.encode_command(p.Command(i % p.SEQ_MODULUS, 1023, 1023))
            return hello  # the Hello again: answered with the same session, which no one can use

        kinds = ("replayed", "moved", "forged", "flipped", "downgraded", "hello")
        plan = [kinds[i % len(kinds)] for i in range(10_000)]
        deliver(attacker, car, [attack(kind, i) for i, kind in enumerate(plan)])
        counters, sent = dict(car.link.counters), collections.Counter(plan)
        assert not moves and car.duties == (0, 0), f"the car moved: {moves[:5]}"
        assert counters["accepted"] == 0 and counters["received"] == 1 + len(plan) and every_datagram_counted(car)
        # A flipped bit lands in the header (malformed, or version 1), the session (replay) or the rest (bad_mac).
        assert counters["replay"] >= sent["replayed"] and counters["bad_mac"] >= sent["moved"] + sent["forged"]
        assert counters["unauthenticated"] >= sent["downgraded"]
        assert counters["sessions"] == 1 and counters["duplicate"] == sent["hello"]
        # The car still obeys its paired driver, who takes over the unused session at once.
        with CarClient(format_address(car.address), key) as driver:
            driver.connect()
            drive(driver, 0.5, 3)
        assert moves and set(moves) == {(512, 512)}


def test_replaying_a_rebooted_drivers_session_does_not_move_the_car(key):
    with CarSimServer(config(), key) as car, FaultProxy(format_address(car.address), config=TAP) as tap:
        car.start(), tap.start()
        with CarClient(format_address(tap.address), key) as before_reboot:
            before_reboot.connect()
            drive(before_reboot, 0.8, 10)
        captured = tap.captured("to_car")
        with CarClient(format_address(car.address), key) as after_reboot, attacker_socket(car) as attacker:
            after_reboot.connect()  # answered once the watchdog has stopped the old session's motors
            moves = record_moves(car)
            for data in captured:
                drive(after_reboot, 0.3, 1)
                deliver(attacker, car, [data])
        counters = dict(car.link.counters)
    old_commands = sum(d[1] == p.KIND_COMMAND_V2 for d in captured)
    assert moves and set(moves) == {(307, 307)}, f"an old command moved the car: {set(moves)}"
    assert counters["replay"] == old_commands and counters["busy"] >= 1  # the old Hello, while driven
    assert counters["sessions"] == 2


@pytest.mark.parametrize("driver_key, counted", [("wrong", "bad_mac"), ("insecure", "unauthenticated")])
def test_a_driver_without_the_key_cannot_move_the_car(key, driver_key, counted):
    with CarSimServer(config(), key) as car:
        moves = record_moves(car.start())
        with CarClient(format_address(car.address), None if driver_key == "insecure" else generate_key()) as client:
            with pytest.raises(LinkError, match="unreachable"):
                client.connect(timeout=0.3)
            drive(client, 1.0, 20)
        deadline = time.monotonic() + 1
        while car.link.counters["received"] < client.counters["sent"] + client.counters["hellos"]:
            assert time.monotonic() < deadline
            time.sleep(0.005)
        assert not moves and car.link.counters[counted] == car.link.counters["received"] > 20


def test_the_driver_rides_out_a_reboot_of_the_car(key):
    with CarSimServer(config(), key) as car:
        car.start()
        address = format_address(car.address)
        client = CarClient(address, key)
        client.connect()
        drive(client, 0.5, 3)
    try:
        with CarSimServer(CarSimConfig(listen=address, time_scale=SCALE), key) as rebooted:
            moves = record_moves(rebooted.start())
            deadline = time.monotonic() + 3
            while not moves and time.monotonic() < deadline:
                drive(client, 0.5, 1)  # the car fell silent: the client says Hello again by itself
            counters = dict(rebooted.link.counters)
    finally:
        client.close()
    assert moves and client.counters["sessions"] == 2
    assert counters["sessions"] == 1 and counters["replay"] >= 1  # commands of the session the reboot ended
