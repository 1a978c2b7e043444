"""The driver's side of the link: send motor commands, read the car's sensor replies."""

from __future__ import annotations

import collections
import socket
import time

from stochact.link import LinkError, format_address, parse_address
from stochact.link.auth import CarKey, new_nonce
from stochact.link.protocol import (
    KIND_WELCOME,
    MAX_DATAGRAM,
    SEQ_MODULUS,
    SESSION_SEQ_LIMIT,
    Command,
    DecodeError,
    DropReason,
    Sensors,
    Session,
    classify_seq,
    decode_sensors,
    decode_welcome,
    encode_command,
    encode_hello,
    pwm_to_duty,
)

CAR_SILENCE_S = 0.5
"""A car that stays silent this long may have rebooted: say Hello again (version 1: accept any reply
counter again, since a rebooted car restarts it)."""


class CarClient:
    """Sends (left, right) PWM in [0, 1] with increasing sequence numbers; keeps the newest sensor reply.

    `key` is the car's pairing key: the client says Hello, and seals every command in the session the
    car's Welcome names; the first one, sent at once, answers the car's challenge. None speaks the unauthenticated version 1, for a bench test. Replies are read
    without blocking: `latest` is the newest reading ever received, and `poll()` drains what has
    arrived, dropping (and counting) forged, late, duplicated and corrupt replies.
    """

    def __init__(self, car: str, key: CarKey | None, *, first_seq: int = 0):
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
        self.key = key
        self.session: Session | None = None
        self._hello_nonce: bytes | None = None  # the Hello still waiting for its Welcome
        self._seq_limit = SEQ_MODULUS if key is None else SESSION_SEQ_LIMIT
        self.seq = first_seq % self._seq_limit
        self._last: Command | None = None  # the newest command, resent to answer a Welcome
        self.latest: Sensors | None = None
        self.latest_at: float | None = None  # when `latest` arrived (time.monotonic())
        self._reply_seq: int | None = None  # the car's reply counter, restarted by each session
        self._heard_at: float | None = None  # when the car last said something authentic
        self.counters: collections.Counter[str] = collections.Counter()
        self.refused = False  # an ICMP error said nothing listens at the car's address

    def _transmit(self, datagram: bytes, counter: str) -> None:
        try:
            self.sock.send(datagram)
            self.counters[counter] += 1
        except ConnectionRefusedError:
            self.refused = True  # the OS reports an earlier datagram's ICMP 'port unreachable' here
        except BlockingIOError:
            self.counters["send_buffer_full"] += 1  # like a loss on the air: the next period resends

    def _car_silent(self) -> bool:
        return self._heard_at is None or time.monotonic() - self._heard_at > CAR_SILENCE_S

    def send(self, left: float, right: float) -> int:
        """Send one command (and a Hello while there is no session, or the car has gone silent).

        Returns its sequence number. Before the first Welcome there is no session to seal a command
        in, so only the Hello goes out.
        """
        seq = self.seq
        command = self._last = Command(seq, pwm_to_duty(left), pwm_to_duty(right))
        if self.key is None:
            self._transmit(encode_command(command), "sent")
        elif self.session is not None:
            self._transmit(self.session.seal_command(command), "sent")
        if self.key is not None and self._car_silent():
            # After the command: a car that is alive applies it, and its Welcome to this changes nothing
            # unless answered.
            self._hello_nonce = self._hello_nonce or new_nonce()
            self._transmit(encode_hello(self.key, self._hello_nonce), "hellos")
        self.seq = (seq + 1) % self._seq_limit
        return seq

    def _welcome(self, data: bytes) -> None:
        """Start the session a Welcome to our pending Hello names, and answer its challenge at once with
        the newest command sealed in it (the car applies it, and replies in the new session)."""
        expected = self._hello_nonce or (self.session.driver_nonce if self.session else None)
        if expected is None:
            raise DecodeError(DropReason.REPLAY, "a welcome with no hello of ours")
        car_nonce = decode_welcome(self.key, data, expected)
        if self._hello_nonce is None:
            raise DecodeError(DropReason.DUPLICATE, "the current session's welcome again")
        self.session = Session(self.key, car_nonce, self._hello_nonce)
        self._hello_nonce, self._reply_seq, self._heard_at = None, None, time.monotonic()
        self.counters["sessions"] += 1
        if self._last is not None:
            self._transmit(self.session.seal_command(self._last), "answers")

    def _open(self, data: bytes) -> Sensors | None:
        """The reading a datagram holds (None for a Welcome); DecodeError if it is to be dropped."""
        if self.key is None:
            return decode_sensors(data)
        if len(data) >= 2 and data[1] == KIND_WELCOME:
            self._welcome(data)
            return None
        if self.session is None:
            raise DecodeError(DropReason.REPLAY, "a reading before any session")
        return self.session.open_sensors(data)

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
                reading = self._open(data)
            except DecodeError as err:
                self.counters[err.reason.value] += 1
                continue
            if reading is None:
                continue
            last = self._reply_seq
            if self.key is None and self._car_silent():
                last = None
            reason = classify_seq(reading.seq, last, wraps=self.key is None)
            if reason is not None:
                self.counters[reason.value] += 1
                continue
            self.counters["accepted"] += 1
            self.counters["watchdog_stops"] += reading.watchdog_stopped  # reported once per stop
            self.latest = reading
            self.latest_at = self._heard_at = time.monotonic()
            self._reply_seq = reading.seq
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
        hint = ("? A paired car ignores unauthenticated commands: drop --insecure." if self.key is None
                else ", and paired with this key?")
        raise LinkError(
            f"car at {format_address(self.address)} unreachable ({why}); "
            f"is `stochact car-sim` running or the car powered and on the network{hint}"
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
