# Runs under MicroPython (see run.mjs): replays a firmware trace recorded under CPython and prints, as one JSON
# line, what the firmware did with it. `firmware` (.py or mpy-cross's .mpy) and trace.json are in the cwd.
import binascii
import json

import firmware


def hexed(data):
    return binascii.hexlify(data).decode()


class Replay:
    """The hardware and clock of one CarLink: hands out what CPython's run was given, in the same order, and
    logs what the firmware does with it."""

    def __init__(self, inputs, outputs):
        self.inputs = inputs
        self.outputs = outputs

    def take(self, kind):
        return self.inputs[kind].pop(0)

    def settimeout(self, seconds):
        pass

    def recvfrom(self, size):
        received = self.take("recv")
        if received is None:
            raise OSError(110)  # timed out
        return binascii.unhexlify(received[0])[:size], tuple(received[1])

    def sendto(self, data, addr):
        self.outputs.append(["send", hexed(data)])

    def ticks_ms(self):
        return self.take("ticks")

    def read_sensors(self):
        return self.take("sensors")

    def random_bytes(self, n):
        return binascii.unhexlify(self.take("random"))


class Motor:
    def __init__(self, side, outputs):
        self.side = side
        self.outputs = outputs

    def duty(self, value):
        self.outputs.append(["duty", self.side, value])


results = []
for link_trace in json.load(open("trace.json")):
    outputs = []
    firmware.print = lambda *args: outputs.append(["print", " ".join(str(a) for a in args)])
    hardware = Replay(link_trace["inputs"], outputs)
    key = None if link_trace["key"] is None else binascii.unhexlify(link_trace["key"])
    link = firmware.CarLink(hardware, key, Motor("left", outputs), Motor("right", outputs), hardware.read_sensors,
                            hardware.ticks_ms, watchdog_ms=link_trace["watchdog_ms"],
                            random_bytes=hardware.random_bytes)
    for call in link_trace["calls"]:
        if call[0] == "poll":
            outputs.append(["returned", link.poll(call[1])])
        elif call[0] == "handle":
            outputs.append(["returned", link.handle(binascii.unhexlify(call[1]), tuple(call[2]))])
        else:
            outputs.append(["returned", link.check_watchdog()])
    results.append({"outputs": outputs, "counters": link.counters, "left": [k for k, v in link_trace["inputs"].items() if v]})
print(json.dumps(results))
