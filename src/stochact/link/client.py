"""The driver's side of the link: send motor commands, read the car's sensor replies."""

from __future__ import annotations

import collections
import socket
import time

from stochact.link import LinkError, format_address, parse_address
from stochact.link.protocol import (
    MAX_DATAGRAM,
    SEQ_MODULUS,
    Command,
    DecodeError,
    Sensors,
    classify_seq,
    decode_sensors,
    encode_command,
    pwm_to_duty,
)

SENSOR_WINDOW_RESET_S = 0.5
"""A car that stays silent this long may have rebooted (its reply counter restarts): accept any seq."""


class CarClient:
    """Sends (left, right) PWM in [0, 1] with increasing sequence numbers; keeps the newest sensor reply.

    Replies are read without blocking: `latest` is the newest reading ever received, and `poll()`
    drains what has arrived, dropping (and counting) late, duplicated and corrupt replies.
    """

    def __init__(self, car: str, *, first_seq: int = 0):
        self.car = car
        host, port = parse_address(car)
        if port == 0:
            raise LinkError(f"car address needs a port, got {car!r}")
        try:
            self.address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except socket.gaierror as err:
            raise LinkError(f"cannot resolve car host {host!r}: {err.strerror}") from None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # connect(): the kernel filters replies to this peer and reports ICMP 'port unreachable'.
        self.sock.connect(self.address)
        self.sock.setblocking(False)
        self.seq = first_seq % SEQ_MODULUS
        self.latest: Sensors | None = None
        self.latest_at: float | None = None
        self.counters: collections.Counter[str] = collections.Counter()
        self.refused = False  # an ICMP error said nothing listens at the car's address

    def send(self, left: float, right: float) -> int:
        """Send one command; returns its sequence number."""
        seq = self.seq
        datagram = encode_command(Command(seq, pwm_to_duty(left), pwm_to_duty(right)))
        try:
            self.sock.send(datagram)
            self.counters["sent"] += 1
        except ConnectionRefusedError:
            self.refused = True  # the OS reports an earlier datagram's ICMP 'port unreachable' here
        except BlockingIOError:
            self.counters["send_buffer_full"] += 1  # like a loss on the air: the next period resends
        self.seq = (seq + 1) % SEQ_MODULUS
        return seq

    def poll(self) -> Sensors | None:
        """Drain replies that have arrived; returns the newest valid one (or None if none arrived)."""
        newest = None
        while True:
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except BlockingIOError:
                return newest
            except ConnectionRefusedError:
                self.refused = True
                continue
            self.counters["received"] += 1
            try:
                reading = decode_sensors(data)
            except DecodeError as err:
                self.counters[err.reason.value] += 1
                continue
            last = self.latest.seq if self.latest is not None else None
            if self.latest_at is not None and time.monotonic() - self.latest_at > SENSOR_WINDOW_RESET_S:
                last = None
            reason = classify_seq(reading.seq, last)
            if reason is not None:
                self.counters[reason.value] += 1
                continue
            self.counters["accepted"] += 1
            self.counters["watchdog_stops"] += reading.watchdog_stopped  # reported once per stop
            self.latest, self.latest_at = reading, time.monotonic()
            newest = reading

    def connect(self, timeout: float = 2.0, interval: float = 0.05) -> Sensors:
        """Send stop commands until the car answers; LinkError naming the address if it does not."""
        deadline = time.monotonic() + timeout
        self.refused = False
        while time.monotonic() < deadline:
            self.send(0.0, 0.0)
            time.sleep(interval)
            reading = self.poll()
            if reading is not None:
                return reading
            if self.refused:  # ICMP 'port unreachable': the host is up but nothing listens on the port
                break
        why = "nothing listens there" if self.refused else f"no reply within {timeout:g} s"
        raise LinkError(
            f"car at {format_address(self.address)} unreachable ({why}); "
            "is `stochact car-sim` running or the car powered and on the network?"
        )

    def stop(self, repeats: int = 3) -> None:
        """Best effort motors-off (the car's watchdog stops it anyway after 0.5 s)."""
        for _ in range(repeats):
            self.send(0.0, 0.0)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> CarClient:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


__all__ = ["CarClient"]
