"""Wire format, and the firmware's filtering and watchdog, checked without a network or a task.

Version 1 (unauthenticated, `--insecure`) first, then version 2: the handshake and its challenge, the
rate limit on Hellos, sealed commands and replies, and everything a forger or a replayer could try,
straight against the firmware's `CarLink`.
"""

import hashlib
import hmac
import inspect
import os
import shlex
import struct
import subprocess
import textwrap

import numpy as np
import pytest

from stochact.link import LinkError, parse_address
from stochact.link import protocol as p
from stochact.link.auth import KEY_SIZE, CarKey, generate_key, new_nonce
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


DRIVER = ("127.0.0.1", 9)
"""Where the fake socket's datagrams come from unless queued with another source."""


class FakeSocket:
    """A UDP socket that hands out queued datagrams and keeps what was sent (and to whom)."""

    def __init__(self):
        self.inbox, self.sent, self.sent_to = [], [], []

    def settimeout(self, _):
        pass

    def recvfrom(self, size):
        if not self.inbox:
            raise OSError(110, "timed out")
        item = self.inbox.pop(0)
        data, addr = item if isinstance(item, tuple) else (item, DRIVER)
        return data[:size], addr

    def sendto(self, data, addr):
        self.sent.append(data)
        self.sent_to.append(addr)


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
    """A version-1 car (no key)."""
    sock, clock = FakeSocket(), FakeClock()
    link = fw.CarLink(sock, None, FakePWM(), FakePWM(), lambda: 0b00011000, clock)
    return link, sock, clock


def deliver(link, sock, data, source=DRIVER):
    sock.inbox.append((data, source))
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

    tree = ast.parse(inspect.getsource(fw))
    imported = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imported <= {"ustruct", "struct", "uhashlib", "hashlib", "ubinascii", "binascii", "uos", "os",
                        "machine", "network", "socket", "time", "wifi_config"}, imported
    # Of the modules both interpreters have, only what MicroPython's (ESP8266 port) provides.
    micropython_has = {"hashlib": {"sha256"}, "binascii": {"unhexlify"}, "os": {"urandom"},
                       "struct": {"pack", "unpack"}}
    used = {(node.value.id, node.attr) for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in micropython_has}
    assert all(attr in micropython_has[module] for module, attr in used), used
    assert not any(isinstance(node, (ast.JoinedStr, ast.AnnAssign)) for node in ast.walk(tree))
    assert not any(isinstance(node, ast.FunctionDef) and (node.returns or any(a.annotation for a in node.args.args))
                   for node in ast.walk(tree))


# ---- version 2: authenticated ----------------------------------------------------------------

def every_datagram_counted(link):
    return sum(link.counters[name] for name in fw.OUTCOMES) == link.counters["received"]


def test_v2_sizes_agree_with_the_firmware():
    assert (p.HELLO_SIZE, p.WELCOME_SIZE, p.COMMAND_V2_SIZE, p.SENSORS_V2_SIZE) == (26, 34, 34, 36)
    assert (fw.HELLO_SIZE, fw.COMMAND_V2_SIZE, fw.KEY_SIZE) == (p.HELLO_SIZE, p.COMMAND_V2_SIZE, KEY_SIZE)
    assert p.MAX_DATAGRAM == fw.MAX_DATAGRAM >= p.SENSORS_V2_SIZE
    assert {p.KIND_HELLO, p.KIND_COMMAND_V2} == {fw.KIND_HELLO, fw.KIND_COMMAND_V2}


@pytest.mark.parametrize("key_size", [0, 1, 32, 64, 65, 200])
def test_firmware_hmac_equals_cpythons(key_size):
    rng = np.random.default_rng(key_size)
    key = rng.bytes(key_size)
    for size in (0, 1, 26, 55, 64, 119, 300):
        message = rng.bytes(size)
        assert fw.Hmac(key).digest(message) == hmac.new(key, message, hashlib.sha256).digest()


def test_firmware_tag_equals_the_hosts():
    key = generate_key()
    message = b"\x5a\x23" + bytes(range(30))
    assert fw.Hmac(key.secret).tag(message) == key.tag(message) and len(key.tag(message)) == 16
    assert fw.same_bytes(b"abc", b"abc") and not fw.same_bytes(b"abc", b"abd") and not fw.same_bytes(b"ab", b"abc")


def test_key_never_shows():
    key = generate_key()
    assert key.secret.hex() not in repr(key) and key.secret.hex() not in str(key)
    with pytest.raises(ValueError, match="32 bytes, got 5"):
        CarKey(b"short")


@pytest.fixture
def secure_car():
    """A paired car (version 2) and its key."""
    key, sock, clock = generate_key(), FakeSocket(), FakeClock()
    link = fw.CarLink(sock, key.secret, FakePWM(), FakePWM(), lambda: 0b00011000, clock)
    return link, sock, clock, key


def handshake(link, sock, key, driver_nonce=None, source=DRIVER):
    """Say Hello as a driver would; returns the session the car's Welcome (its challenge) names."""
    driver_nonce = driver_nonce or new_nonce()
    sock.inbox.append((p.encode_hello(key, driver_nonce), source))
    link.poll(0)
    assert sock.sent_to[-1] == source, "no Welcome"
    return p.Session(key, p.decode_welcome(key, sock.sent[-1], driver_nonce), driver_nonce)


def test_sealed_commands_move_the_car_and_replies_verify(secure_car):
    link, sock, _, key = secure_car
    session = handshake(link, sock, key)
    assert link.counters["challenged"] == 1 and link.counters["sessions"] == 0  # a challenge, no session yet
    assert deliver(link, sock, b"") == (0, 0)
    assert deliver(link, sock, session.seal_command(p.Command(1, 600, 500))) == (600, 500)  # the answer
    assert link.counters["sessions"] == 1
    reply = session.open_sensors(sock.sent[-1])
    assert (reply.seq, reply.ack, reply.bits) == (0, 1, 0b00011000)
    assert deliver(link, sock, session.seal_command(p.Command(1, 9, 9))) == (600, 500)  # duplicate: a poll
    assert session.open_sensors(sock.sent[-1]).seq == 1
    assert deliver(link, sock, session.seal_command(p.Command(0, 9, 9))) == (600, 500)  # late
    assert deliver(link, sock, session.seal_command(p.Command(70000, 700, 0))) == (700, 0)  # u32: no wrap
    c = link.counters
    assert (c["accepted"], c["duplicate"], c["stale"], c["replies"]) == (2, 1, 1, 4) and every_datagram_counted(link)


def test_forged_and_bit_flipped_commands_are_dropped(secure_car):
    link, sock, _, key = secure_car
    session = handshake(link, sock, key)
    deliver(link, sock, session.seal_command(p.Command(1, 600, 500)))
    sent = len(sock.sent)
    # The session nonce travels in clear, so a forger has it; without the key the tag is all it lacks.
    wrong_key = p.Session(generate_key(), session.car_nonce, session.driver_nonce)
    real = session.seal_command(p.Command(2, 1023, 0))
    forgeries = [wrong_key.seal_command(p.Command(2, 1023, 0)), real[:-16] + bytes(16)]
    for bit in range(len(real) * 8):
        flipped = bytearray(real)
        flipped[bit // 8] ^= 1 << (bit % 8)
        forgeries.append(bytes(flipped))
    for data in forgeries:
        assert deliver(link, sock, data) == (600, 500)
    c = link.counters
    # A flip in the header makes another kind, one in the session field names another session; the rest
    # (and both forgeries) fail the tag.
    assert c["malformed"] + c["unauthenticated"] == 2 * 8 and c["replay"] == 8 * 8
    assert c["bad_mac"] == len(real) * 8 - 10 * 8 + 2
    assert c["accepted"] == 1 and len(sock.sent) == sent and every_datagram_counted(link)  # no reply to a forgery
    assert deliver(link, sock, real) == (1023, 0)  # the genuine one still lands


def test_a_rebooted_car_refuses_the_captured_session(secure_car):
    link, sock, clock, key = secure_car
    hello_nonce = new_nonce()
    session = handshake(link, sock, key, hello_nonce)
    captured = [p.encode_hello(key, hello_nonce)] + [session.seal_command(p.Command(s, 800, 800)) for s in range(5)]
    for data in captured[1:]:
        deliver(link, sock, data)
    rebooted = fw.CarLink(FakeSocket(), key.secret, FakePWM(), FakePWM(), lambda: 0, clock)
    for _ in range(3):
        # The old Hello is challenged with a fresh nonce, then heard again only after HELLO_INTERVAL_MS;
        # the commands name the session before the reboot, and none answers the challenge.
        for data in captured:
            assert deliver(rebooted, rebooted.sock, data) == (0, 0)
    c = rebooted.counters
    assert (c["accepted"], c["sessions"], c["challenged"], c["throttled"], c["replay"]) == (0, 0, 1, 2, 15)
    assert every_datagram_counted(rebooted)


def test_a_rebooted_driver_takes_over_and_its_old_session_is_dead(secure_car):
    link, sock, clock, key = secure_car
    old = handshake(link, sock, key)
    old_commands = [old.seal_command(p.Command(s, 800, 800)) for s in range(1, 4)]
    deliver(link, sock, old_commands[0])
    # The driver reboots and says Hello from a new port: challenged, and the old session goes on meanwhile.
    clock.ms += fw.HELLO_INTERVAL_MS
    new = handshake(link, sock, key, source=("127.0.0.1", 10))
    assert new.car_nonce != old.car_nonce and deliver(link, sock, old_commands[1]) == (800, 800)
    # Its first command answers the challenge: the new session replaces the old one, whose commands are dead.
    assert deliver(link, sock, new.seal_command(p.Command(0, 300, 300)), ("127.0.0.1", 10)) == (300, 300)
    assert link.counters["sessions"] == 2
    for data in old_commands:
        assert deliver(link, sock, data) == (300, 300)
    assert link.counters["replay"] == 3 and every_datagram_counted(link)


def test_the_watchdog_does_not_reopen_a_sessions_window(secure_car):
    """Version 1 reopened it so a restarted driver could count from 0; in version 2 that is a new session."""
    link, sock, clock, key = secure_car
    session = handshake(link, sock, key)
    early = session.seal_command(p.Command(1, 900, 900))
    deliver(link, sock, early)
    deliver(link, sock, session.seal_command(p.Command(2, 0, 0)))
    clock.ms += fw.WATCHDOG_MS
    link.poll(0)
    assert link.counters["watchdog_stops"] == 1
    assert deliver(link, sock, early) == (0, 0) and link.counters["stale"] == 1


def test_a_paired_car_refuses_version_1_and_says_why_once(secure_car, capsys):
    link, sock, _, key = secure_car
    handshake(link, sock, key)
    sent = len(sock.sent)
    for seq in range(5):
        assert deliver(link, sock, command(seq)) == (0, 0)
    assert link.counters["unauthenticated"] == 5 and len(sock.sent) == sent
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "unauthenticated" in lines[0] and "stochact car-pair" in lines[0]


def test_a_forged_hello_gets_no_welcome(secure_car):
    link, sock, _, _ = secure_car
    sock.inbox.append(p.encode_hello(generate_key(), new_nonce()))
    link.poll(0)
    assert link.counters["bad_mac"] == 1 and link.car_nonce is None and not link.challenges and not sock.sent


def test_a_replayed_hello_never_disturbs_the_session_in_control(secure_car):
    link, sock, clock, key = secure_car
    recorded = p.encode_hello(key, new_nonce())  # an earlier session's Hello, recorded off the air
    session = handshake(link, sock, key)
    own_hello = p.encode_hello(key, session.driver_nonce)  # and this session's own
    deliver(link, sock, session.seal_command(p.Command(0, 1, 1)))  # the answer: the session is in control
    for seq in range(1, 200):
        clock.ms += 20  # 50 commands a second, each between two replayed Hellos from other sockets
        deliver(link, sock, recorded, ("10.0.0.66", 4000 + seq % 3))
        assert deliver(link, sock, session.seal_command(p.Command(seq, 100 + seq, 500))) == (100 + seq, 500)
        assert sock.sent_to[-1] == DRIVER and session.open_sensors(sock.sent[-1]).ack == seq
        deliver(link, sock, own_hello, ("10.0.0.66", 5000))
    c = link.counters
    assert (c["accepted"], c["sessions"]) == (1 + 199, 1) and link.car_nonce == session.car_nonce
    # The replays were challenged now and then, within the rate limit (4 sources); nobody answered one.
    assert 2 <= c["challenged"] <= 4 * (199 * 20 // fw.HELLO_INTERVAL_MS + 1) and c["throttled"] >= 199
    assert every_datagram_counted(link)


def test_the_answer_is_sealed_over_both_nonces(secure_car):
    link, sock, clock, key = secure_car
    first = handshake(link, sock, key)
    deliver(link, sock, first.seal_command(p.Command(1, 600, 600)))
    clock.ms += fw.HELLO_INTERVAL_MS
    challenge = handshake(link, sock, key)  # answered below only by people without its driver nonce or key
    wrong = [p.Session(key, challenge.car_nonce, new_nonce()),  # a replayer's guess at the driver nonce
             p.Session(generate_key(), challenge.car_nonce, challenge.driver_nonce)]  # a forger's key
    for session in wrong:
        assert deliver(link, sock, session.seal_command(p.Command(2, 1023, 1023))) == (600, 600)
    assert link.counters["bad_mac"] == 2 and link.counters["sessions"] == 1 and link.car_nonce == first.car_nonce
    assert deliver(link, sock, challenge.seal_command(p.Command(2, 50, 60))) == (50, 60)
    assert link.counters["sessions"] == 2 and link.car_nonce == challenge.car_nonce


def test_hellos_are_rate_limited_per_source_and_in_all(secure_car):
    link, sock, clock, key = secure_car
    hashed = []
    tag = link.mac.tag
    link.mac.tag = lambda message: hashed.append(message) or tag(message)
    recorded = p.encode_hello(key, new_nonce())
    # One source: heard once per HELLO_INTERVAL_MS, whatever it sends in between, and the same challenge
    # each time (a driver whose Welcome was lost gets it again).
    for ms in range(0, 3 * fw.HELLO_INTERVAL_MS):
        clock.ms += 1
        deliver(link, sock, recorded, ("10.0.0.66", 4000))
    assert link.counters["challenged"] == 3 and link.counters["throttled"] == 3 * fw.HELLO_INTERVAL_MS - 3
    assert len(hashed) == 3 + 1 and len(set(sock.sent)) == 1  # three checks, one Welcome sealed once
    # Many sources (one recorded Hello from each of many ports): HELLO_BURST per interval in all.
    clock.ms += fw.HELLO_INTERVAL_MS
    for port in range(100):
        deliver(link, sock, recorded, ("10.0.0.66", 5000 + port))
    assert link.counters["challenged"] == 3 + fw.HELLO_BURST
    assert len(link.hello_sources) <= fw.HELLO_BURST and len(link.challenges) == 1
    # The paired driver's own Hello is heard within an interval of any such flood from one source.
    clock.ms += fw.HELLO_INTERVAL_MS
    for ms in range(fw.HELLO_INTERVAL_MS):
        clock.ms += 1
        deliver(link, sock, recorded, ("10.0.0.66", 4000))
    session = handshake(link, sock, key)
    assert deliver(link, sock, session.seal_command(p.Command(0, 700, 700))) == (700, 700)
    assert link.counters["sessions"] == 1 and every_datagram_counted(link)


def test_unanswered_challenges_are_bounded(secure_car):
    link, sock, clock, key = secure_car
    sessions = []
    for n in range(fw.CHALLENGES + 3):
        clock.ms += fw.HELLO_INTERVAL_MS
        sessions.append(handshake(link, sock, key))
    assert len(link.challenges) == fw.CHALLENGES
    assert deliver(link, sock, sessions[0].seal_command(p.Command(0, 1, 1))) == (0, 0)  # forgotten: replay
    assert deliver(link, sock, sessions[-1].seal_command(p.Command(0, 2, 2))) == (2, 2)
    assert link.counters["replay"] == 1 and link.counters["sessions"] == 1


def test_paired_firmware_drops_junk_without_crashing(secure_car):
    link, sock, _, key = secure_car
    session = handshake(link, sock, key)
    deliver(link, sock, session.seal_command(p.Command(1, 600, 500)))
    rng = np.random.default_rng(0)
    junk = [rng.bytes(int(n)) for n in rng.integers(0, 80, size=300)]
    junk += [b"\x5a\x23" + session.car_nonce + rng.bytes(24), bytes(1000), b"\x5a\x21" + bytes(30)]
    for data in junk:
        assert deliver(link, sock, data) == (600, 500)
    assert link.counters["accepted"] == 1 and every_datagram_counted(link)


def test_driver_side_drops_replies_of_other_sessions_and_keys():
    key = generate_key()
    sock, clock = FakeSocket(), FakeClock()
    car = fw.CarLink(sock, key.secret, FakePWM(), FakePWM(), lambda: 3, clock)
    first = handshake(car, sock, key)
    deliver(car, sock, first.seal_command(p.Command(0, 1, 1)))
    old_reply = sock.sent[-1]
    assert first.open_sensors(old_reply).bits == 3
    clock.ms += fw.WATCHDOG_MS
    car.poll(0)
    second = handshake(car, sock, key)  # the driver rebooted
    reasons = {}
    for name, session, data in [
        ("replay", second, old_reply),
        ("bad_mac", p.Session(generate_key(), first.car_nonce, first.driver_nonce), old_reply),
        ("unauthenticated", second, p.encode_sensors(p.Sensors(1, 1, 0))),
        ("malformed", second, old_reply[:-1]),
    ]:
        with pytest.raises(p.DecodeError) as err:
            session.open_sensors(data)
        reasons[name] = err.value.reason.value
    assert reasons == {name: name for name in reasons}
    with pytest.raises(p.DecodeError, match="another hello"):
        p.decode_welcome(key, sock.sent[-1], first.driver_nonce)


MICROPYTHON = os.environ.get("STOCHACT_MICROPYTHON")
"""A command that runs the MicroPython script named after it (the unix port, or the WebAssembly port
under Node); where CI has one, the firmware is checked under the real interpreter too."""


@pytest.mark.skipif(not MICROPYTHON, reason="set STOCHACT_MICROPYTHON to a MicroPython command")
def test_firmware_runs_under_micropython(tmp_path):
    key, driver_nonce = generate_key(), new_nonce()
    script = tmp_path / "check.py"
    script.write_text(textwrap.dedent(f"""
        import binascii
        firmware = {{"__name__": "firmware"}}
        exec({inspect.getsource(fw)!r}, firmware)
        for size in (0, 32, 65, 200):
            print(binascii.hexlify(firmware["Hmac"](bytes(range(size))).digest(b"stochact" * size)).decode())

        class Socket:
            sent = []
            def sendto(self, data, addr):
                self.sent.append(data)

        class Motor:
            def duty(self, value):
                self.value = value

        sock, left = Socket(), Motor()
        car = firmware["CarLink"](sock, {key.secret!r}, left, Motor(), lambda: 5, lambda: 0,
                                  random_bytes=lambda n: b"N" * n)
        print(car.handle({p.encode_hello(key, driver_nonce)!r}, None))
        print(binascii.hexlify(sock.sent[-1]).decode())
    """))
    result = subprocess.run([*shlex.split(MICROPYTHON), str(script)], capture_output=True, text=True, timeout=120,
                            stdin=subprocess.DEVNULL)
    lines = result.stdout.split()
    assert result.returncode == 0 and len(lines) == 6, result.stdout + result.stderr[-2000:]
    for size, line in zip((0, 32, 65, 200), lines):
        assert line == hmac.new(bytes(range(size)), b"stochact" * size, hashlib.sha256).hexdigest()
    assert lines[4] == "challenged"
    assert p.decode_welcome(key, bytes.fromhex(lines[5]), driver_nonce) == b"N" * 8
