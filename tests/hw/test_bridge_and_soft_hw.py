"""The soft arm's I/O bridge protocol and hardware devices against emulated firmware."""

import numpy as np
import pytest

from server.hw.bridge import BridgeError, IOBridge, frame, unframe
from server.hw.feetech import STSBus
from server.hw.soft_arm import HwPneumatics, HwTendonMotors
from tests.hw.emulators import BridgeEmulator, STSEmulator


@pytest.fixture
def rig():
    bridge_emu, sts_emu = BridgeEmulator(), STSEmulator()
    ports = [bridge_emu.open_port(), sts_emu.open_port()]
    bridge = IOBridge(ports[0])
    yield bridge_emu, sts_emu, bridge, STSBus(ports[1])
    for p in ports:
        p.close()
    bridge_emu.close()
    sts_emu.close()


def test_frame_checksum_is_the_xor_of_the_body():
    # "POS?" = 0x50 ^ 0x4F ^ 0x53 ^ 0x3F = 0x73
    assert frame("POS?") == b"$POS?*73\n"
    assert unframe(b"$POS?*73\r\n") == "POS?"
    with pytest.raises(BridgeError, match="checksum"):
        unframe(b"$POS?*74\n")


def test_tendon_motors_command_slides_and_winders(rig):
    bridge_emu, sts_emu, bridge, bus = rig
    motors = HwTendonMotors(bridge, bus, [1, 2, 3, 4], 2000, 1500, np.full(4, 2048))
    motors.move_to(np.array([10, -20, 30, -40]), np.array([5, -5, 100, 0]))
    assert bridge_emu.steps == [10, -20, 30, -40]
    assert b"$STEP,10,-20,30,-40,2000*" in bytes(bridge_emu.received)
    c1, c2 = motors.positions()  # replies come in bus order, after the broadcast was handled
    assert [sts_emu.present(i) for i in (1, 2, 3, 4)] == [2053, 2043, 2148, 2048]
    np.testing.assert_array_equal(c1, [10, -20, 30, -40])
    np.testing.assert_array_equal(c2, [5, -5, 100, 0])
    motors.stop()
    assert b"$HALT*" in bytes(bridge_emu.received)


def test_pneumatics_duties_in_permille_and_flagged_readings_are_nan(rig):
    bridge_emu, _, bridge, _ = rig
    pneu = HwPneumatics(bridge)
    pneu.actuate(np.array([0.25, 1.0]), np.array([False, True]))
    assert (bridge_emu.pumps, bridge_emu.vents) == ([250, 1000], [0, 1])
    bridge_emu.pressures, bridge_emu.flags = [105000, 110000], [0, 1]
    p = pneu.read_pressures()
    assert p[0] == bridge_emu.sent[0] and abs(p[0] - 105000) < 100 and np.isnan(p[1])
    pneu.safe(vent=True)
    assert bridge_emu.pumps == [0, 0] and bridge_emu.vents == [1, 1]


def test_a_late_reply_is_skipped_not_taken_for_the_next_one(rig):
    bridge_emu, _, bridge, _ = rig
    bridge_emu.late = bridge_emu._say("POS,1,2,3,4")  # reply to a POS? that had timed out
    bridge.safe(vent=True)  # expects OK: the POS line before it is skipped
    assert bridge_emu.safe_calls[-1] == 1 and bridge.stale_replies == 1
    bridge_emu.late = bridge_emu._say("OK")
    pressures, flags = bridge.pressures()
    assert pressures.tolist() == bridge_emu.sent and flags.tolist() == [0, 0]
    assert bridge.stale_replies == 2


def test_refusal_and_silence_raise(rig):
    bridge_emu, _, bridge, _ = rig
    with pytest.raises(BridgeError, match="refused"):
        bridge.request("FLY")
    bridge_emu.silent = True
    with pytest.raises(BridgeError, match="no reply"):
        bridge.request("POS?")
