"""Someone on the car's network, over loopback: forging, replaying and downgrading must never move the car.

A tap (a FaultProxy with no faults) captures a real session; the attacker then sends from its own
socket. "Moving the car" is any non-zero duty the firmware writes to the simulated motors.
"""

import collections
import socket
import threading
import time

import numpy as np
import pytest

from stochact.link import LinkError, format_address
from stochact.link import protocol as p
from stochact.link.auth import generate_key
from stochact.link.car_server import CarSimConfig, CarSimServer
from stochact.link.client import CarClient
from stochact.link.faults import FaultConfig, FaultProxy
from stochact.link.firmware import main as fw

SCALE = 4.0
TAP = FaultConfig(loss=0.0, duplicate=0.0, reorder=0.0, garbage=0.0)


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
    return sum(counters[name] for name in fw.OUTCOMES) == counters["received"]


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
        # The old Hello still verifies, so the car challenges it; its Welcome names the new car nonce in
        # clear, but every old command names the session before the reboot, and without the key no
        # command can answer the challenge.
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
            return hello  # the Hello again: throttled, or answered with the same challenge

        kinds = ("replayed", "moved", "forged", "flipped", "downgraded", "hello")
        plan = [kinds[i % len(kinds)] for i in range(10_000)]
        deliver(attacker, car, [attack(kind, i) for i, kind in enumerate(plan)])
        counters, sent = dict(car.link.counters), collections.Counter(plan)
        assert not moves and car.duties == (0, 0), f"the car moved: {moves[:5]}"
        assert counters["accepted"] == 0 and counters["received"] == 1 + len(plan) and every_datagram_counted(car)
        # A flipped bit lands in the header (malformed, or version 1), the session (replay) or the rest (bad_mac).
        assert counters["replay"] >= sent["replayed"] and counters["bad_mac"] >= sent["moved"] + sent["forged"]
        assert counters["unauthenticated"] >= sent["downgraded"]
        assert counters["sessions"] == 0 and counters["challenged"] + counters["throttled"] == 1 + sent["hello"]
        # The car still obeys its paired driver, who answers a challenge of its own at once.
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
    assert counters["replay"] == old_commands  # the old Hello, while driven, is challenged and never answered
    assert counters["challenged"] + counters["throttled"] >= 2 and counters["sessions"] == 2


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
        counters = car.link.counters
        assert not moves and counters[counted] >= 1 and counters["received"] > 20
        assert counters[counted] + counters["throttled"] == counters["received"]  # Hellos past the rate limit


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


class HelloFlood:
    """Replays one recorded Hello at `rate` datagrams/s from its own socket until stopped (at most `limit`)."""

    def __init__(self, car: CarSimServer, hello: bytes, rate: float, limit: int = 200_000):
        self.sock, self.hello, self.rate, self.limit = attacker_socket(car), hello, rate, limit
        self.sent, self._stop = 0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        start = time.monotonic()
        while not self._stop.is_set() and self.sent < self.limit:
            ahead = start + self.sent / self.rate - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            try:
                self.sock.send(self.hello)
                self.sent += 1
            except OSError:
                pass  # the car's buffer is full: the flood does what it can

    def __enter__(self) -> "HelloFlood":
        self._thread.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


def command_applied(client: CarClient, duty: float, resend_s: float = 0.02, limit_s: float = 10.0) -> int:
    """Send one new command and resend it until the car's reply acknowledges it; how many copies it took."""
    seq, copies = client.send(duty, duty), 1
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        next_copy = time.monotonic() + resend_s
        while time.monotonic() < next_copy:
            client.poll()
            if client.latest is not None and client.latest.ack == seq:
                return copies
            time.sleep(0.001)
        client.seq = seq  # the same command again: a duplicate to the car if the first one landed
        client.send(duty, duty)
        copies += 1
    raise AssertionError(f"command {seq} never applied; driver counters {dict(client.counters)}")


def test_the_paired_driver_connects_and_keeps_control_through_a_replayed_hello_flood(key):
    hello = capture_a_session(key)[0]
    assert hello[1] == p.KIND_HELLO
    with CarSimServer(config(), key) as car:
        started = time.monotonic()
        car.start()
        with HelloFlood(car, hello, rate=2000) as flood:
            while car.link.counters["received"] < 200:  # the flood is on before the driver says Hello
                time.sleep(0.005)
            with CarClient(format_address(car.address), key) as driver:
                driver.connect(timeout=10)
                session = car.link.car_nonce
                copies = []
                while len(copies) < 40 or (flood.sent < 3000 and len(copies) < 20_000):
                    copies.append(command_applied(driver, 0.2 + 0.01 * (len(copies) % 50)))
            flooded = flood.sent
        counters = dict(car.link.counters)
        simulated_ms = (time.monotonic() - started) * SCALE * 1000
    assert car.link.car_nonce == session and counters["sessions"] == 1  # never taken over, never starved
    assert counters["accepted"] >= 1 + len(copies) and sum(copies) <= 2 * len(copies), copies  # as they came
    assert flooded >= 3000 and counters["throttled"] > 2000  # the flood was real, and cost the car no hashing
    # Challenges went out within the rate limit only (two sources: the flood and the driver).
    assert counters["challenged"] <= 2 * (simulated_ms // fw.HELLO_INTERVAL_MS + 1)
