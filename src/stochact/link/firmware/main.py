"""stochact car firmware: MicroPython for the ESP8266 on the car (copy as main.py with `mpremote cp`).

It takes motor commands over UDP (docs/car-protocol.md), drives the two motor PWM pins, and answers
each well-formed command with the photosensor bits. Safety lives here, on the car, because the
network cannot be trusted: only commands sealed with the pairing key (`car.key` on the board) in the
current session move the motors; a session changes only when a driver answers the car's fresh
challenge, and new-session attempts are rate-limited, so a replayed Hello cannot take over or lock out
the driver in control; motors stop when no valid command has arrived for WATCHDOG_MS;
duplicated, late and reordered datagrams are dropped by sequence number; forged, replayed,
malformed, oversized and corrupted ones are dropped and counted, and nothing a datagram holds can
raise out of the loop.

All hardware comes in through `CarLink`'s arguments (a UDP socket, two objects with
`machine.PWM`'s `duty(value)`, a function returning the sensor bits, a millisecond clock), so
CPython runs this same file against the simulated car (`stochact.link.car_server`).
Written for MicroPython: no f-strings, dataclasses or typing; `struct`, `hashlib`, `binascii`, `os`
and `time` only. MicroPython has no `hmac` module, so HMAC-SHA256 is built here from `hashlib`.
"""

try:
    import ustruct as struct
except ImportError:
    import struct
try:
    import uhashlib as hashlib
except ImportError:
    import hashlib
try:
    import ubinascii as binascii
except ImportError:
    import binascii
try:
    import uos as os
except ImportError:
    import os

MAGIC = 0x5A
KIND_COMMAND = 0x01  # version 1 (unauthenticated)
KIND_SENSORS = 0x02
KIND_HELLO = 0x21  # version 2
KIND_WELCOME = 0x22
KIND_COMMAND_V2 = 0x23
KIND_SENSORS_V2 = 0x24
PWM_MAX = 1023
COMMAND_SIZE = 9
KEY_SIZE = 32
NONCE_SIZE = 8
TAG_SIZE = 16
HELLO_SIZE = 2 + NONCE_SIZE + TAG_SIZE
COMMAND_V2_SIZE = 2 + NONCE_SIZE + 8 + TAG_SIZE
MAX_DATAGRAM = 64
FLAG_WATCHDOG = 0x01
WATCHDOG_MS = 500
HELLO_INTERVAL_MS = 200  # one Hello per source is heard per interval...
HELLO_BURST = 4  # ...and this many from all sources together
CHALLENGES = 8  # unanswered Welcomes kept; the oldest is forgotten first
SEQ_MODULUS = 65536
KEY_FILE = "car.key"

# Every received datagram lands in exactly one of OUTCOMES; the other counters count events.
OUTCOMES = ("accepted", "challenged", "throttled", "oversized", "malformed", "checksum", "unauthenticated",
            "replay", "bad_mac", "duplicate", "stale")
COUNTERS = ("received",) + OUTCOMES + ("sessions", "replies", "watchdog_stops")
ANSWERED = ("accepted", "duplicate", "stale")
REFUSED_V1 = ("refused an unauthenticated (version 1) datagram: this car takes only commands sealed with "
              "its pairing key; pair the driver with `stochact car-pair` (docs/car-protocol.md)")


def crc8(data):
    """CRC-8/SMBUS (poly 0x07, init 0), bitwise: no table, so no RAM spent on one."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            if crc & 0x80:
                crc = ((crc << 1) ^ 0x07) & 0xFF
            else:
                crc = (crc << 1) & 0xFF
    return crc


class Hmac:
    """HMAC-SHA256 (RFC 2104) with one key; the padded keys are made once, not per datagram."""

    def __init__(self, key):
        if len(key) > 64:
            key = hashlib.sha256(key).digest()
        key = key + bytes(64 - len(key))
        self.inner = bytes([b ^ 0x36 for b in key])
        self.outer = bytes([b ^ 0x5C for b in key])

    def digest(self, message):
        inner = hashlib.sha256(self.inner + message).digest()
        return hashlib.sha256(self.outer + inner).digest()

    def tag(self, message):
        return self.digest(message)[:TAG_SIZE]


def same_bytes(a, b):
    """Constant-time comparison, so a wrong tag's refusal time says nothing about the right one."""
    if len(a) != len(b):
        return False
    diff = 0
    for x, y in zip(a, b):
        diff |= x ^ y
    return diff == 0


def load_key(path=KEY_FILE):
    """The pairing key from its file (a line of hex), or None if there is none; ValueError if damaged."""
    try:
        with open(path) as file:
            text = file.read().strip()
    except OSError:
        return None
    key = binascii.unhexlify(text)
    if len(key) != KEY_SIZE:
        raise ValueError("car.key must hold 32 bytes as 64 hex digits")
    return key


def _subtract(a, b):
    return a - b


class CarLink:
    """The car's side of the link: one datagram at a time, watchdog checked on every poll.

    `key` is the pairing key (bytes); None speaks the unauthenticated version 1, for a bench test.
    With a key, a sealed Hello is answered with a Welcome naming a fresh car nonce: a challenge, which
    changes nothing yet. The first command that names that nonce and is sealed over both nonces answers
    it, and only then does the new session replace the old one. Anyone can replay a recorded Hello, but
    without the key no one can answer the fresh challenge; and Hellos are heard at most once per
    HELLO_INTERVAL_MS per source and HELLO_BURST times per interval in all, so a flood of them costs
    the car no hashing and cannot crowd out the paired driver's own Hello.
    """

    def __init__(self, sock, key, left_pwm, right_pwm, read_sensors, ticks_ms, ticks_diff=None,
                 watchdog_ms=WATCHDOG_MS, random_bytes=None):
        self.sock = sock
        self.mac = None if key is None else Hmac(key)
        self.left_pwm = left_pwm
        self.right_pwm = right_pwm
        self.read_sensors = read_sensors
        self.ticks_ms = ticks_ms
        self.ticks_diff = ticks_diff or _subtract  # MicroPython: time.ticks_diff (wrapping ms clock)
        self.watchdog_ms = watchdog_ms
        self.random_bytes = random_bytes or os.urandom
        self.counters = {}
        for name in COUNTERS:
            self.counters[name] = 0
        self.car_nonce = None  # the session: None until a challenge is answered (and always, without a key)
        self.driver_nonce = None
        self.challenges = []  # unanswered: (driver nonce, car nonce, Welcome datagram), oldest first
        self.hello_sources = {}  # source address -> ticks of its last Hello heard
        self.hello_times = [None] * HELLO_BURST  # ticks of the last HELLO_BURST Hellos heard, a ring
        self.hello_next = 0
        self.last_seq = None  # None: accept any sequence number (a new session; v1 also after the watchdog)
        self.last_valid_ms = None
        self.reply_seq = 0
        self.stopped = True
        self.tripped = False  # the watchdog fired since the last reply (reported once, in FLAG_WATCHDOG)
        self.told_v1 = False  # said once why version 1 is refused
        self.set_motors(0, 0)

    def set_motors(self, left, right):
        self.left_pwm.duty(left)
        self.right_pwm.duty(right)

    def handle(self, data, addr):
        """Use or drop one datagram. Returns the name of the counter it landed in."""
        self.counters["received"] += 1
        if self.mac is None:
            verdict = self._classify_v1(data)
        else:
            verdict = self._classify(data, addr)
        self.counters[verdict] += 1
        if verdict in ANSWERED:
            # Well-formed: answer it, so a driver can poll the sensors by repeating its last command.
            self._reply(addr)
        return verdict

    def _classify_v1(self, data):
        if len(data) > COMMAND_SIZE:
            return "oversized"
        if len(data) != COMMAND_SIZE or data[0] != MAGIC or data[1] != KIND_COMMAND:
            return "malformed"
        if crc8(data[:-1]) != data[-1]:
            return "checksum"
        _, _, seq, left, right = struct.unpack("<BBHHH", data[:-1])
        if left > PWM_MAX or right > PWM_MAX:
            return "malformed"
        if self.last_seq is not None:
            ahead = (seq - self.last_seq) % SEQ_MODULUS
            if ahead == 0:
                return "duplicate"
            if ahead >= SEQ_MODULUS // 2:
                return "stale"
        return self._apply(seq, left, right)

    def _classify(self, data, addr):
        if len(data) > COMMAND_V2_SIZE:
            return "oversized"
        if len(data) < 2 or data[0] != MAGIC:
            return "malformed"
        kind = data[1]
        if kind == KIND_COMMAND:
            if not self.told_v1:
                print(REFUSED_V1)
                self.told_v1 = True
            return "unauthenticated"
        if kind == KIND_HELLO:
            return self._hello(data, addr)
        if kind != KIND_COMMAND_V2 or len(data) != COMMAND_V2_SIZE:
            return "malformed"
        # The session is checked before the tag, so junk aimed at the car costs it no hashing.
        car_nonce = data[2:2 + NONCE_SIZE]
        challenge = None
        if car_nonce == self.car_nonce:
            driver_nonce = self.driver_nonce
        else:
            challenge = self._challenge_naming(car_nonce)
            if challenge is None:
                return "replay"
            driver_nonce = challenge[0]
        body = data[:-TAG_SIZE]
        if not same_bytes(self.mac.tag(driver_nonce + body), data[-TAG_SIZE:]):
            return "bad_mac"
        seq, left, right = struct.unpack("<IHH", body[2 + NONCE_SIZE:])
        if left > PWM_MAX or right > PWM_MAX:
            return "malformed"
        if challenge is not None:
            self._start_session(challenge)  # the challenge is answered: this command opens the session
        elif self.last_seq is not None:  # plain order: a session's numbers never wrap
            if seq == self.last_seq:
                return "duplicate"
            if seq < self.last_seq:
                return "stale"
        return self._apply(seq, left, right)

    def _hello(self, data, addr):
        """Answer a sealed Hello with a challenge; the session in control is left as it is."""
        if len(data) != HELLO_SIZE:
            return "malformed"
        if self._throttled(addr, self.ticks_ms()):  # before the tag: a flood costs no hashing
            return "throttled"
        if not same_bytes(self.mac.tag(data[:-TAG_SIZE]), data[-TAG_SIZE:]):
            return "bad_mac"
        driver_nonce = data[2:2 + NONCE_SIZE]
        welcome = None
        for challenge in self.challenges:
            if challenge[0] == driver_nonce:
                welcome = challenge[2]  # our Welcome was lost: the same challenge again
        if welcome is None:
            car_nonce = self.random_bytes(NONCE_SIZE)
            body = struct.pack("<BB", MAGIC, KIND_WELCOME) + car_nonce + driver_nonce
            welcome = body + self.mac.tag(body)
            if len(self.challenges) >= CHALLENGES:
                self.challenges.pop(0)
            self.challenges.append((driver_nonce, car_nonce, welcome))
        self._send(welcome, addr)
        return "challenged"

    def _throttled(self, addr, now):
        """Whether a Hello from `addr` comes too soon after its last one, or after too many from anyone.

        Times older than the interval, or from the far side of a wrap of the tick counter, have expired.
        """
        last = self.hello_sources.get(addr)
        if last is not None and 0 <= self.ticks_diff(now, last) < HELLO_INTERVAL_MS:
            return True
        oldest = self.hello_times[self.hello_next]
        if oldest is not None and 0 <= self.ticks_diff(now, oldest) < HELLO_INTERVAL_MS:
            return True
        self.hello_times[self.hello_next] = now
        self.hello_next = (self.hello_next + 1) % HELLO_BURST
        if addr not in self.hello_sources and len(self.hello_sources) >= HELLO_BURST:
            # At most HELLO_BURST - 1 other sources were heard within the interval: forget the rest.
            for source in list(self.hello_sources):
                if not 0 <= self.ticks_diff(now, self.hello_sources[source]) < HELLO_INTERVAL_MS:
                    del self.hello_sources[source]
        self.hello_sources[addr] = now
        return False

    def _challenge_naming(self, car_nonce):
        for challenge in self.challenges:
            if challenge[1] == car_nonce:
                return challenge
        return None

    def _start_session(self, challenge):
        self.challenges.remove(challenge)
        self.driver_nonce, self.car_nonce = challenge[0], challenge[1]
        self.last_seq = None
        self.reply_seq = 0
        self.counters["sessions"] += 1

    def _apply(self, seq, left, right):
        self.last_seq = seq
        self.last_valid_ms = self.ticks_ms()
        self.stopped = False
        self.set_motors(left, right)
        return "accepted"

    def _reply(self, addr):
        flags = FLAG_WATCHDOG if self.tripped else 0
        self.tripped = False
        ack = self.last_seq if self.last_seq is not None else 0
        bits = self.read_sensors() & 0xFF
        if self.mac is None:
            body = struct.pack("<BBHHBB", MAGIC, KIND_SENSORS, self.reply_seq, ack, bits, flags)
            datagram = body + bytes([crc8(body)])
            self.reply_seq = (self.reply_seq + 1) % SEQ_MODULUS
        else:
            body = (struct.pack("<BB", MAGIC, KIND_SENSORS_V2) + self.car_nonce
                    + struct.pack("<IIBB", self.reply_seq, ack, bits, flags))
            datagram = body + self.mac.tag(self.driver_nonce + body)
            self.reply_seq += 1
        if self._send(datagram, addr):
            self.counters["replies"] += 1

    def _send(self, datagram, addr):
        try:
            self.sock.sendto(datagram, addr)
            return True
        except OSError:
            return False  # the driver went away; the watchdog handles the rest

    def check_watchdog(self):
        """Stop the motors once no valid command has arrived for watchdog_ms."""
        if self.stopped or self.last_valid_ms is None:
            return
        if self.ticks_diff(self.ticks_ms(), self.last_valid_ms) >= self.watchdog_ms:
            self.set_motors(0, 0)
            self.stopped = True
            self.tripped = True
            if self.mac is None:
                self.last_seq = None  # version 1: the next controller may start from any sequence number
            self.counters["watchdog_stops"] += 1

    def poll(self, timeout_ms):
        """Wait up to timeout_ms for one datagram, handle it, then check the watchdog."""
        self.check_watchdog()
        self.sock.settimeout(timeout_ms / 1000)
        try:
            data, addr = self.sock.recvfrom(MAX_DATAGRAM)
        except OSError:  # timeout, or an ICMP error from a driver that went away
            data = None
        if data is not None:
            self.handle(data, addr)
        self.check_watchdog()

    def run(self, poll_ms=20):
        while True:
            self.poll(poll_ms)


# ---- board wiring (ESP8266 on the TI-RSLK chassis) ------------------------------------------
# Motor PWM on GPIO4 (D2, left) and GPIO5 (D1, right), forward direction tied on the motor driver.
# The ESP8266 lacks pins for eight sensors, so the sensor bar is read through a PCF8574 I2C
# expander (SDA GPIO12, SCL GPIO14); its inputs read 1 over the dark line.
LEFT_PIN = 4
RIGHT_PIN = 5
I2C_SDA = 12
I2C_SCL = 14
PCF8574_ADDR = 0x20
PWM_FREQ = 1000
UDP_PORT = 4210


def main():  # pragma: no cover - runs on the board
    import machine
    import network
    import socket
    import time

    insecure = False
    try:
        import wifi_config  # a file on the board: SSID = "...", PASSWORD = "...", optionally INSECURE = True
        insecure = getattr(wifi_config, "INSECURE", False)
        sta = network.WLAN(network.STA_IF)
        sta.active(True)
        sta.connect(wifi_config.SSID, wifi_config.PASSWORD)
        while not sta.isconnected():
            time.sleep_ms(100)
        print("car at", sta.ifconfig()[0], "port", UDP_PORT)
    except ImportError:
        print("no wifi_config.py; using the existing WiFi setup")
    try:
        key = load_key()
    except ValueError as err:
        print("car.key is damaged (" + str(err) + "); make a new one with `stochact car-pair`")
        return
    if key is None and not insecure:
        print("no car.key on the board, so the motors stay off: run `stochact car-pair`, then "
              "`mpremote cp ~/.config/stochact/car.key :car.key` (or INSECURE = True in wifi_config.py "
              "for a bench test)")
        return
    if key is None:
        print("WARNING: INSECURE = True: no authentication, anyone on this network can drive the car")
    left = machine.PWM(machine.Pin(LEFT_PIN), freq=PWM_FREQ, duty=0)
    right = machine.PWM(machine.Pin(RIGHT_PIN), freq=PWM_FREQ, duty=0)
    i2c = machine.I2C(sda=machine.Pin(I2C_SDA), scl=machine.Pin(I2C_SCL))

    def read_sensors():
        try:
            return i2c.readfrom(PCF8574_ADDR, 1)[0]
        except OSError:
            return 0  # sensor bar unplugged: report a plain floor rather than crash

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("0.0.0.0", UDP_PORT))
    link = CarLink(sock, key, left, right, read_sensors, time.ticks_ms, time.ticks_diff)
    try:
        link.run()
    finally:
        link.set_motors(0, 0)


if __name__ == "__main__":
    main()
