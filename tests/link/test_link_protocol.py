"""Wire format, and the firmware's filtering and watchdog, checked without a network or a task."""

import struct

import numpy as np
import pytest

from stochact.link import LinkError, parse_address
from stochact.link import protocol as p
from stochact.link.firmware import main as fw


def test_sizes_fit_the_documented_layout():
    assert (p.COMMAND_SIZE, p.SENSORS_SIZE, fw.COMMAND_SIZE) == (9, 9, 9)
    data = p.encode_command(p.Command(seq=0x1234, left=1023, right=7))
    assert data[:2] == b"\x5a\x01" and data[2:4] == b"\x34\x12"
    assert struct.unpack("<HH", data[4:8]) == (1023, 7) and data[8] == p.crc8(data[:8])


def test_crc8_check_value():
    assert p.crc8(b"123456789") == 0xF4  # CRC-8/SMBUS catalogue check value
    assert fw.crc8(b"123456789") == 0xF4


@pytest.mark.parametrize("seq", [0, 1, 65535])
def test_round_trip(seq):
    cmd = p.Command(seq, 512, 1023)
    assert p.decode_command(p.encode_command(cmd)) == cmd
    reading = p.Sensors(seq, ack=seq ^ 0xFF, bits=0b00011000, flags=p.FLAG_WATCHDOG)
    assert p.decode_sensors(p.encode_sensors(reading)) == reading
    assert reading.bit_list() == [0, 0, 0, 1, 1, 0, 0, 0] and reading.watchdog_stopped


def test_every_single_bit_flip_is_caught():
    data = p.encode_command(p.Command(77, 300, 400))
    for i in range(len(data) * 8):
        bad = bytearray(data)
        bad[i // 8] ^= 1 << (i % 8)
        with pytest.raises(p.DecodeError) as err:
            p.decode_command(bytes(bad))
        assert err.value.reason in (p.DropReason.CHECKSUM, p.DropReason.MALFORMED)


@pytest.mark.parametrize("data, reason", [
    (b"", p.DropReason.MALFORMED),
    (b"\x5a\x01\x00", p.DropReason.MALFORMED),
    (bytes(200), p.DropReason.OVERSIZED),
    (p.encode_sensors(p.Sensors(1, 1, 0)), p.DropReason.MALFORMED),  # a sensor frame sent to the car
])
def test_decode_rejects(data, reason):
    with pytest.raises(p.DecodeError) as err:
        p.decode_command(data)
    assert err.value.reason is reason


def test_command_validation_names_the_value():
    with pytest.raises(ValueError, match="1024"):
        p.Command(0, 1024, 0)
    with pytest.raises(ValueError, match="nan"):
        p.pwm_to_duty(float("nan"))
    assert p.pwm_to_duty(1.0) == 1023 and p.pwm_to_duty(0.0) == 0


def test_sequence_order_wraps():
    assert p.classify_seq(0, 65535) is None  # wrapped forward
    assert p.classify_seq(65535, 0) is p.DropReason.STALE
    assert p.classify_seq(5, 5) is p.DropReason.DUPLICATE
    assert p.classify_seq(5, None) is None


def test_parse_address():
    assert parse_address("127.0.0.1:4210") == ("127.0.0.1", 4210)
    for bad in ("127.0.0.1", ":80", "host:99999", "host:x"):
        with pytest.raises(LinkError, match="HOST:PORT"):
            parse_address(bad)


class FakeSocket:
    """A UDP socket that hands out queued datagrams and keeps what was sent."""

    def __init__(self):
        self.inbox, self.sent = [], []

    def settimeout(self, _):
        pass

    def recvfrom(self, size):
        if not self.inbox:
            raise OSError(110, "timed out")
        return self.inbox.pop(0)[:size], ("127.0.0.1", 9)

    def sendto(self, data, addr):
        self.sent.append(data)


class FakePWM:
    def __init__(self):
        self.value = None

    def duty(self, value):
        self.value = value


class FakeClock:
    def __init__(self):
        self.ms = 1000

    def __call__(self):
        return self.ms


@pytest.fixture
def car():
    sock, clock = FakeSocket(), FakeClock()
    link = fw.CarLink(sock, FakePWM(), FakePWM(), lambda: 0b00011000, clock)
    return link, sock, clock


def deliver(link, sock, data):
    sock.inbox.append(data)
    link.poll(0)
    return link.left_pwm.value, link.right_pwm.value


def command(seq, left=600, right=500):
    return p.encode_command(p.Command(seq, left, right))


def test_firmware_uses_newest_and_replies_in_host_format(car):
    link, sock, _ = car
    assert deliver(link, sock, command(10)) == (600, 500)
    reply = p.decode_sensors(sock.sent[-1])
    assert (reply.ack, reply.bits, reply.watchdog_stopped) == (10, 0b00011000, False)
    assert deliver(link, sock, command(10, 1, 1)) == (600, 500)  # duplicate
    assert deliver(link, sock, command(9, 2, 2)) == (600, 500)  # late / reordered
    assert deliver(link, sock, command(12, 700, 0)) == (700, 0)  # a gap (lost 11) is fine
    assert link.counters["duplicate"] == 1 and link.counters["stale"] == 1 and link.counters["accepted"] == 2


def test_firmware_drops_junk_without_crashing(car):
    link, sock, _ = car
    deliver(link, sock, command(1))
    rng = np.random.default_rng(0)
    junk = [rng.bytes(int(n)) for n in rng.integers(0, 80, size=300)]
    good_header_bad_crc = command(2)[:-1] + bytes([command(2)[-1] ^ 0x55])
    over_range = struct.pack("<BBHHH", 0x5A, 0x01, 3, 2000, 0)
    over_range += bytes([p.crc8(over_range)])
    for data in junk + [good_header_bad_crc, over_range, bytes(1000)]:
        assert deliver(link, sock, data) == (600, 500)
    c = link.counters
    assert c["checksum"] >= 1 and c["oversized"] >= 1 and c["malformed"] >= 1
    assert c["accepted"] == 1 and c["received"] == 1 + len(junk) + 3
    assert c["oversized"] + c["malformed"] + c["checksum"] == len(junk) + 3


def test_firmware_watchdog_stops_and_reopens_the_window(car):
    link, sock, clock = car
    deliver(link, sock, command(500))
    clock.ms += 499
    link.poll(0)
    assert (link.left_pwm.value, link.counters["watchdog_stops"]) == (600, 0)
    clock.ms += 1
    link.poll(0)
    assert (link.left_pwm.value, link.right_pwm.value, link.counters["watchdog_stops"]) == (0, 0, 1)
    # A restarted driver counting from 0 is heard once the watchdog has fired.
    assert deliver(link, sock, command(0, 300, 300)) == (300, 300)


def test_firmware_flags_a_watchdog_stop_once(car):
    link, sock, clock = car
    deliver(link, sock, command(1))
    clock.ms += 600
    link.poll(0)
    deliver(link, sock, command(2))
    deliver(link, sock, command(3))
    flags = [p.decode_sensors(d).watchdog_stopped for d in sock.sent]
    assert flags == [False, True, False]
    sent = len(sock.sent)
    link.handle(b"\x5a\x01" + bytes(7), ("127.0.0.1", 9))  # malformed: no reply, no crash
    assert len(sock.sent) == sent


def test_firmware_stays_within_micropython():
    """The board runs MicroPython: no f-strings, annotations, dataclasses or host-only imports."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(fw))
    imported = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imported <= {"ustruct", "struct", "machine", "network", "socket", "time", "wifi_config"}, imported
    assert not any(isinstance(node, (ast.JoinedStr, ast.AnnAssign)) for node in ast.walk(tree))
    assert not any(isinstance(node, ast.FunctionDef) and (node.returns or any(a.annotation for a in node.args.args))
                   for node in ast.walk(tree))
