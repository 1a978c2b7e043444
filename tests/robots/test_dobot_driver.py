"""The Dobot driver against the simulated Magician: framing, moves, the workspace box, alarms, the watchdog and
every way the port or the device can fail, each a one-line RobotError with the arm left stopped."""

import errno
import struct

import numpy as np
import pytest

from stochact.robots import ArmAlarm, RobotError, WorkspaceError
from stochact.robots.dobot import FrameReader, DobotConfig, DobotMagician, alarm_codes, open_error, pack
from stochact.robots.driver import Workspace

from tests.robots.conftest import FAST


def test_frames_match_the_published_protocol():
    assert pack(10, 0) == bytes.fromhex("AAAA020A00F6")  # GetPose, the protocol document's example
    frame = pack(84, 3, struct.pack("<B4f", 2, 200.0, 0.0, 50.0, 0.0))
    assert frame[2] == 2 + 17 and sum(frame[3:]) % 256 == 0
    reader = FrameReader()
    corrupt = frame[:-1] + bytes([frame[-1] ^ 1])
    noisy = b"\x01\x02" + corrupt + pack(10, 0) + frame
    frames = reader.feed(noisy[:9]) + reader.feed(noisy[9:])  # split mid-frame, as serial reads are
    assert [f.cmd_id for f in frames] == [10, 84] and reader.garbage > 2  # the corrupt frame is dropped, not misread
    assert [f.cmd_id for f in FrameReader().feed(frame + pack(10, 0))] == [84, 10]
    assert alarm_codes(bytes([0, 0b10, 0, 0, 0, 0, 0, 0, 0b1])) == [9, 64]


def connect(sim, **options):
    return DobotMagician(DobotConfig(port=sim.port, **{**FAST, **options}))


def test_moves_reach_their_targets_and_the_gripper_follows(sim):
    arm = connect(sim)
    try:
        arm.home()
        assert np.allclose(sim.position, arm.home_position, atol=0.01)
        for delta in ([10, 0, 0], [10, 0, 0], [0, -10, 10]):
            arm.move_by(delta)
            arm.wait_step()
        arm.set_gripper(True)
        arm.wait_step()
        state = arm.state()
        np.testing.assert_allclose(state.position, arm.home_position + [20, -10, 10], atol=0.01)
        assert state.gripper_closed and sim.gripper == (1, 1)
    finally:
        arm.close()


def test_the_workspace_box_is_enforced_before_anything_is_sent(sim):
    arm = connect(sim)
    try:
        arm.home()
        sent = len(sim.received)
        with pytest.raises(WorkspaceError, match=r"outside the workspace box .* nothing was sent"):
            arm.move_to([400.0, 0.0, 40.0])
        assert len(sim.received) == sent
    finally:
        arm.close()


def test_an_alarm_stops_the_arm_with_one_line(sim):
    # A box the arm cannot reach at its far corner: the simulated firmware raises "target out of reach".
    arm = DobotMagician(DobotConfig(port=sim.port, **FAST), Workspace((150, -50, 0), (400, 50, 60)), (235, 0, 40))
    try:
        arm.home()
        arm.move_to([390.0, 0.0, 40.0])
        with pytest.raises(ArmAlarm, match=r"^Dobot Magician alarm, arm stopped: 0x11 target out of reach") as err:
            arm.wait_step()
            arm.state()
        assert "\n" not in str(err.value)
        assert not sim.moving and not sim.queue
    finally:
        arm.close()


def test_the_watchdog_stops_a_move_when_commands_stop(sim):
    arm = connect(sim, watchdog_s=0.5, time_scale=1.0)
    try:
        arm.home()
        sim.speed = 20.0  # mm/s: the 80 mm move below would take 4 s
        arm.move_to([235.0, 80.0, 40.0])
        sent = sim.received[-1][0]
        assert sim.wait_until(lambda s: s.force_stops and s.force_stops[-1] > sent, limit=10.0)
        assert sim.force_stops[-1] - sent >= 0.5  # not before its time
        assert sim.wait_until(lambda s: not s.moving)
        assert sim.position[1] < 60.0, "the arm kept going long after the commands stopped"
        assert sim.wait_until(lambda s: arm.watchdog_stops == 1)
    finally:
        arm.close()


def test_no_such_port_and_permission_denied_are_one_line():
    with pytest.raises(RobotError, match=r"^no serial device /dev/ttyUSB-missing: is the Dobot plugged in"):
        DobotMagician(DobotConfig(port="/dev/ttyUSB-missing"))
    message = open_error(__file__, PermissionError(errno.EACCES, "Permission denied"))
    assert "permission denied" in message and "dialout" in message and "\n" not in message


@pytest.mark.parametrize("mode, message", [("garbage", "answers garbage"), ("silent", "stopped answering")])
def test_a_device_that_answers_garbage_or_nothing(sim, mode, message):
    sim.mode = mode
    with pytest.raises(RobotError, match=message):
        connect(sim, reply_timeout_s=0.3)


def test_a_device_that_stops_answering_mid_session_leaves_the_arm_stopped(sim):
    arm = connect(sim, reply_timeout_s=0.3)
    try:
        arm.home()
        sim.mode = "silent"
        with pytest.raises(RobotError, match="stopped answering"):
            arm.move_by([10, 0, 0])
    finally:
        arm.close()
    assert not sim.moving
