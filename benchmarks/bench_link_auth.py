"""The car link's authentication: time per datagram of the MAC and of the car's whole handling of a command.

    OMP_NUM_THREADS=1 python benchmarks/bench_link_auth.py
    OMP_NUM_THREADS=1 python benchmarks/bench_link_auth.py --micropython micropython
    OMP_NUM_THREADS=1 python benchmarks/bench_link_auth.py --micropython \
        "node node_modules/@micropython/micropython-webassembly-pyscript/micropython.mjs"

One JSON line per figure. The car's figures come from one snippet run twice, in this process (CPython)
and, with `--micropython CMD` (a command that runs the MicroPython script named after it: the unix
port, or the WebAssembly port under Node), under MicroPython; either way it is the firmware file itself that runs:
  firmware_tag        `Hmac.tag` over a 26-byte command body (+ the 8-byte driver nonce)
  car_command_v2      `CarLink.handle` of a sealed command: check the tag, move the motors, seal the reply
  car_command_v1      the same for the unauthenticated version 1 (a CRC each way), for comparison
The driver's side, CPython only:
  driver_exchange     seal one command and open one reply (`hmac` from the standard library)
At 5 Hz the car handles 10 commands a second (each is sent, then repeated as a sensor poll).
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import subprocess
import tempfile
import time
from pathlib import Path

from stochact.link import protocol
from stochact.link.auth import generate_key, new_nonce
from stochact.link.firmware import main as firmware

FIRMWARE = Path(firmware.__file__)

# Runs under CPython and MicroPython alike: no f-strings, only what the firmware itself may use.
CAR_SNIPPET = """
import json
import struct
import sys
import time

firmware = {"__name__": "firmware"}
exec(FIRMWARE_SOURCE, firmware)
try:
    clock, elapsed = time.ticks_us, time.ticks_diff
except AttributeError:
    clock, elapsed = (lambda: time.perf_counter() * 1e6), (lambda a, b: a - b)
INTERPRETER = " ".join([sys.implementation.name, ".".join([str(v) for v in sys.implementation.version[:3]]),
                        getattr(sys.implementation, "_machine", sys.platform)])


class Sink:
    def settimeout(self, _):
        pass

    def sendto(self, data, addr):
        pass


class Motor:
    def duty(self, value):
        pass


def timed(what, run, datagrams):
    start = clock()
    run()
    us = elapsed(clock(), start) / datagrams
    print(json.dumps({"interpreter": INTERPRETER, "what": what, "us_per_datagram": round(us, 2),
                      "datagrams": datagrams}))


key = bytes(range(32))
mac = firmware["Hmac"](key)
car_nonce, driver_nonce = b"C" * 8, b"D" * 8
commands, legacy = [], []
for seq in range(N):
    body = struct.pack("<BB", 0x5A, 0x23) + car_nonce + struct.pack("<IHH", seq, 512, 512)
    commands.append(body + mac.tag(driver_nonce + body))
    body = struct.pack("<BBHHH", 0x5A, 0x01, seq, 512, 512)
    legacy.append(body + bytes([firmware["crc8"](body)]))


def tags():
    for data in commands:
        mac.tag(driver_nonce + data[:-16])


def car(link, datagrams):
    def run():
        for data in datagrams:
            link.handle(data, None)
    return run


def make_car(key):
    # No handshake is timed, so no random source is needed (the WebAssembly port has no os.urandom).
    return firmware["CarLink"](Sink(), key, Motor(), Motor(), lambda: 0, lambda: 0, random_bytes=bytes)


paired, unpaired = make_car(key), make_car(None)
paired.car_nonce, paired.driver_nonce = car_nonce, driver_nonce  # as a Hello would have left them
timed("firmware_tag", tags, N)
timed("car_command_v2", car(paired, commands), N)
timed("car_command_v1", car(unpaired, legacy), N)
assert paired.counters["accepted"] == N and unpaired.counters["accepted"] == N
"""


def car_script(datagrams: int) -> str:
    return f"FIRMWARE_SOURCE = {FIRMWARE.read_text()!r}\nN = {datagrams}\n" + CAR_SNIPPET


def driver_exchange(datagrams: int) -> dict:
    """What the driver adds per exchange: one sealed command out, one reply opened."""
    key = generate_key()
    session = protocol.Session(key, new_nonce(), new_nonce())
    body = b"\x5a\x24" + session.car_nonce + bytes(10)
    reply = body + key.tag(session.driver_nonce + body)
    start = time.perf_counter()
    for seq in range(datagrams):
        session.seal_command(protocol.Command(seq, 512, 512))
        session.open_sensors(reply)
    us = (time.perf_counter() - start) / datagrams * 1e6
    return {"interpreter": f"CPython {platform.python_version()}", "what": "driver_exchange",
            "us_per_datagram": round(us, 2), "datagrams": datagrams}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datagrams", type=int, default=5000)
    parser.add_argument("--micropython", help="command that runs the MicroPython script named after it")
    args = parser.parse_args()
    exec(car_script(args.datagrams), {"__name__": "bench"})
    print(json.dumps(driver_exchange(args.datagrams)))
    if args.micropython:
        with tempfile.TemporaryDirectory() as folder:
            script = Path(folder) / "bench_car.py"
            script.write_text(car_script(args.datagrams))
            result = subprocess.run([*shlex.split(args.micropython), str(script)], capture_output=True, text=True,
                                    stdin=subprocess.DEVNULL, timeout=600)
        if result.returncode != 0 or not result.stdout.strip():
            raise SystemExit(f"MicroPython run failed ({result.returncode}): {result.stderr.strip()[-500:]}")
        print(result.stdout.strip())


if __name__ == "__main__":
    main()
