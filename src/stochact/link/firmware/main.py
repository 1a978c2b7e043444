"""stochact car firmware: MicroPython for the ESP8266 on the car (copy as main.py with `mpremote cp`).

It takes motor commands over UDP (docs/car-protocol.md), drives the two motor PWM pins, and answers
each well-formed command with the photosensor bits. Safety lives here, on the car, because the
network cannot be trusted: motors stop when no valid command has arrived for WATCHDOG_MS;
duplicated, late and reordered datagrams are dropped by sequence number; malformed, oversized and
corrupted ones are dropped and counted, and nothing a datagram holds can raise out of the loop.

All hardware comes in through `CarLink`'s arguments (a UDP socket, two objects with
`machine.PWM`'s `duty(value)`, a function returning the sensor bits, a millisecond clock), so
CPython runs this same file against the simulated car (`stochact.link.car_server`).
Written for MicroPython: no f-strings, dataclasses or typing; `struct` and `time` only.
"""

try:
    import ustruct as struct
except ImportError:
    import struct

MAGIC = 0x5A
KIND_COMMAND = 0x01
KIND_SENSORS = 0x02
PWM_MAX = 1023
COMMAND_SIZE = 9
MAX_DATAGRAM = 64
FLAG_WATCHDOG = 0x01
WATCHDOG_MS = 500
SEQ_MODULUS = 65536

COUNTERS = ("received", "accepted", "oversized", "malformed", "checksum", "duplicate", "stale",
            "replies", "watchdog_stops")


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


def _subtract(a, b):
    return a - b


class CarLink:
    """The car's side of the link: one datagram at a time, watchdog checked on every poll."""

    def __init__(self, sock, left_pwm, right_pwm, read_sensors, ticks_ms, ticks_diff=None,
                 watchdog_ms=WATCHDOG_MS):
        self.sock = sock
        self.left_pwm = left_pwm
        self.right_pwm = right_pwm
        self.read_sensors = read_sensors
        self.ticks_ms = ticks_ms
        self.ticks_diff = ticks_diff or _subtract  # MicroPython: time.ticks_diff (wrapping ms clock)
        self.watchdog_ms = watchdog_ms
        self.counters = {}
        for name in COUNTERS:
            self.counters[name] = 0
        self.last_seq = None  # None: accept any sequence number (boot, or after the watchdog fired)
        self.last_valid_ms = None
        self.reply_seq = 0
        self.stopped = True
        self.tripped = False  # the watchdog fired since the last reply (reported once, in FLAG_WATCHDOG)
        self.set_motors(0, 0)

    def set_motors(self, left, right):
        self.left_pwm.duty(left)
        self.right_pwm.duty(right)

    def handle(self, data, addr):
        """Use or drop one datagram. Returns the name of the counter it landed in."""
        self.counters["received"] += 1
        verdict = self._classify(data)
        self.counters[verdict] += 1
        if verdict in ("accepted", "duplicate", "stale"):
            # Well-formed: answer it, so a driver restarting with a low sequence number still hears
            # the car while the watchdog clears the old sequence window.
            self._reply(addr)
        return verdict

    def _classify(self, data):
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
        self.last_seq = seq
        self.last_valid_ms = self.ticks_ms()
        self.stopped = False
        self.set_motors(left, right)
        return "accepted"

    def _reply(self, addr):
        flags = FLAG_WATCHDOG if self.tripped else 0
        self.tripped = False
        ack = self.last_seq if self.last_seq is not None else 0
        payload = struct.pack("<BBHHBB", MAGIC, KIND_SENSORS, self.reply_seq, ack,
                              self.read_sensors() & 0xFF, flags)
        self.reply_seq = (self.reply_seq + 1) % SEQ_MODULUS
        try:
            self.sock.sendto(payload + bytes([crc8(payload)]), addr)
            self.counters["replies"] += 1
        except OSError:
            pass  # the driver went away; the watchdog handles the rest

    def check_watchdog(self):
        """Stop the motors once no valid command has arrived for watchdog_ms."""
        if self.stopped or self.last_valid_ms is None:
            return
        if self.ticks_diff(self.ticks_ms(), self.last_valid_ms) >= self.watchdog_ms:
            self.set_motors(0, 0)
            self.stopped = True
            self.tripped = True
            self.last_seq = None  # the next controller may start from any sequence number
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

    try:
        import wifi_config  # a file on the board: SSID = "...", PASSWORD = "..."
        sta = network.WLAN(network.STA_IF)
        sta.active(True)
        sta.connect(wifi_config.SSID, wifi_config.PASSWORD)
        while not sta.isconnected():
            time.sleep_ms(100)
        print("car at", sta.ifconfig()[0], "port", UDP_PORT)
    except ImportError:
        print("no wifi_config.py; using the existing WiFi setup")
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
    link = CarLink(sock, left, right, read_sensors, time.ticks_ms, time.ticks_diff)
    try:
        link.run()
    finally:
        link.set_motors(0, 0)


if __name__ == "__main__":
    main()
