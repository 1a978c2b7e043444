"""The paired driver's control of the car under a flood of replayed Hellos, on loopback.

    python benchmarks/bench_link_flood.py [--rates 20,1000,10000] [--seconds 4]

An eavesdropper who recorded a Hello from an earlier session replays it at each rate from its own socket at a
simulated car (`stochact.link.car_server`), while a paired driver steps the car at 5 Hz through `RemoteCarEnv`:
once with the driver connected before the flood starts, once with the driver connecting during it. One JSON line
per run: the commands the car applied per second, the driver's own step rate and the car's counters (sessions,
challenged, throttled, ...). Every datagram goes to 127.0.0.1; each run stops by itself after `--seconds`.
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time

from stochact.link import LinkError, format_address
from stochact.link import protocol
from stochact.link.auth import generate_key, new_nonce
from stochact.link.car_server import CarSimConfig, CarSimServer
from stochact.link.remote_env import RemoteCarEnv

CONTROL_HZ = 5


def replay(address, datagram: bytes, rate: float, stop: threading.Event, sent: list[int]) -> None:
    """Send `datagram` to `address` at `rate` per second until `stop` is set."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.connect(address)
        start = time.monotonic()
        while not stop.is_set():
            wait = start + sent[0] / rate - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, 0.01))
                continue
            try:
                sock.send(datagram)
                sent[0] += 1
            except OSError:
                pass  # a full socket buffer: the flood goes on


def run(rate: float, seconds: float, connect_first: bool) -> dict:
    key = generate_key()
    hello = protocol.encode_hello(key, new_nonce())  # recorded from an earlier session
    result: dict = {"flood_per_s": rate, "driver_connects": "before the flood" if connect_first else "during it"}
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0"), key) as car:
        car.start()
        stop, sent = threading.Event(), [0]
        flood = threading.Thread(target=replay, args=(car.address, hello, rate, stop, sent), daemon=True)
        env = RemoteCarEnv(format_address(car.address), key)
        try:
            if connect_first:
                env.reset()
                flood.start()
            else:
                flood.start()
                time.sleep(0.3)
                try:
                    env.reset()
                except LinkError as err:
                    result["error"] = str(err)
            if "error" not in result:
                applied, start = car.link.counters["accepted"], time.monotonic()
                steps = int(seconds * CONTROL_HZ)
                for _ in range(steps):
                    env.step([0.5, 0.5])
                elapsed = time.monotonic() - start
                result["applied_per_s"] = round((car.link.counters["accepted"] - applied) / elapsed, 2)
                result["driver_steps_per_s"] = round(steps / elapsed, 2)
        finally:
            stop.set()
            if flood.is_alive():
                flood.join()
            env.close()
        result["flood_sent"] = sent[0]
        result["car"] = {name: count for name, count in car.link.counters.items() if count}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="20,1000,10000", help="Replayed Hellos per second, comma-separated.")
    parser.add_argument("--seconds", type=float, default=4.0, help="Driving time per run.")
    args = parser.parse_args()
    for rate in (float(r) for r in args.rates.split(",")):
        for connect_first in (True, False):
            print(json.dumps(run(rate, args.seconds, connect_first)), flush=True)


if __name__ == "__main__":
    main()
