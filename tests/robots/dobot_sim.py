"""A simulated Dobot Magician on a pseudo-terminal, speaking the protocol subset stochact's driver uses.

The driver opens `sim.port` (the pty's slave side) as it would /dev/ttyUSB0. The arm: a tool that moves in a
straight line at `speed_mm_s` towards the target of the queued command at the head of the queue, a firmware queue
with indices (start, force stop, clear, current index = the last command finished), a gripper, and an alarm bitmap.
A PTP target out of the Magician's reach (radius 135..320 mm, z -60..170 mm) raises alarm 0x11 and stops the
queue, as the firmware does. `mode` makes it answer garbage or go silent, for the driver's error paths.
"""

from __future__ import annotations

import os
import struct
import threading
import time
import tty

import numpy as np

from stochact.robots import dobot as protocol

REACH_MM = (135.0, 320.0)
Z_RANGE_MM = (-60.0, 170.0)


class SimulatedDobot:
    def __init__(self, speed_mm_s: float = 2000.0, start=(200.0, 0.0, 50.0)):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.speed = speed_mm_s
        self.position = np.array(start, dtype=np.float64)
        self.gripper = (0, 0)  # (enabled, closed) as last commanded
        self.alarms = set()
        self.queue: list[tuple[int, int, bytes]] = []  # (index, cmd_id, params)
        self.next_index = 1
        self.finished_index = 0
        self.running = False
        self.mode = "normal"  # "garbage": answer noise; "silent": answer nothing
        self.received: list[tuple[float, int, int]] = []  # (monotonic time, cmd_id, ctrl) of every frame
        self.force_stops: list[float] = []
        self._reader = protocol.FrameReader()
        self._lock = threading.Lock()
        self._closed = False
        self._threads = [threading.Thread(target=self._serve, daemon=True),
                         threading.Thread(target=self._move, daemon=True)]
        for thread in self._threads:
            thread.start()

    # -- test helpers ------------------------------------------------------------------------------
    def wait_until(self, condition, limit: float = 10.0) -> bool:
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            with self._lock:
                if condition(self):
                    return True
            time.sleep(0.005)
        return False

    @property
    def moving(self) -> bool:
        return self.running and bool(self.queue)

    def close(self) -> None:
        self._closed = True
        for thread in self._threads:
            thread.join(timeout=2.0)
        os.close(self.master)
        os.close(self.slave)

    # -- the firmware ------------------------------------------------------------------------------
    def _serve(self) -> None:
        import select

        while not self._closed:
            ready, _, _ = select.select([self.master], [], [], 0.02)
            if not ready:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            for frame in self._reader.feed(data):
                with self._lock:
                    self.received.append((time.monotonic(), frame.cmd_id, frame.ctrl))
                    reply = self._answer(frame)
                if self.mode == "garbage":
                    os.write(self.master, bytes(range(7, 40)))
                elif self.mode == "normal" and reply is not None:
                    os.write(self.master, protocol.pack(frame.cmd_id, frame.ctrl, reply))

    def _answer(self, frame: protocol.Frame) -> bytes | None:
        cmd, write, queued = frame.cmd_id, frame.ctrl & protocol.RW, frame.ctrl & protocol.QUEUED
        if queued and write:
            index = self.next_index
            self.next_index += 1
            self.queue.append((index, cmd, frame.params))
            return struct.pack("<Q", index)
        if cmd == protocol.GET_POSE:
            return struct.pack("<8f", *self.position, 0.0, 0.0, 0.0, 0.0, 0.0)
        if cmd == protocol.ALARMS:
            if write:
                self.alarms.clear()
                return b""
            bitmap = bytearray(16)
            for code in self.alarms:
                bitmap[code // 8] |= 1 << code % 8
            return bytes(bitmap)
        if cmd == protocol.QUEUE_START:
            self.running = not self.alarms
        elif cmd == protocol.QUEUE_FORCE_STOP:
            self.running = False
            self.force_stops.append(time.monotonic())
        elif cmd == protocol.QUEUE_CLEAR:
            self.queue.clear()
            self.next_index, self.finished_index = 1, 0
        elif cmd == protocol.QUEUE_CURRENT_INDEX:
            return struct.pack("<Q", self.finished_index)
        elif cmd not in (protocol.PTP_COORDINATE_PARAMS, protocol.PTP_COMMON_PARAMS):
            return None  # a command this simulator does not know: the real arm ignores it too
        return b""

    def _move(self) -> None:
        last = time.monotonic()
        while not self._closed:
            time.sleep(0.002)
            now = time.monotonic()
            with self._lock:
                self._advance(now - last)
            last = now

    def _advance(self, dt: float) -> None:
        if not self.running or not self.queue:
            return
        index, cmd, params = self.queue[0]
        if cmd == protocol.PTP_CMD:
            target = np.array(struct.unpack_from("<4f", params, 1)[:3], dtype=np.float64)
            radius = float(np.hypot(*target[:2]))
            if not (REACH_MM[0] <= radius <= REACH_MM[1] and Z_RANGE_MM[0] <= target[2] <= Z_RANGE_MM[1]):
                self.alarms.add(0x11)
                self.running = False
                return
            offset = target - self.position
            distance = float(np.linalg.norm(offset))
            if distance > self.speed * dt:
                self.position += offset / distance * self.speed * dt
                return
            self.position = target
        elif cmd in (protocol.GRIPPER, protocol.SUCTION_CUP):
            self.gripper = (params[0], params[1])
        self.queue.pop(0)
        self.finished_index = index
