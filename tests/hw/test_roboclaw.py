"""RoboClaw packet serial against a byte-level emulated board on a pty."""

import numpy as np
import pytest

from server.hw.roboclaw import RoboClaw, RoboClawCoilDrivers, RoboClawError, crc16
from tests.hw.emulators import RoboClawEmulator, xmodem


@pytest.fixture
def board():
    emu = RoboClawEmulator()
    port = emu.open_port()
    yield emu, port
    port.close()
    emu.close()


def test_crc_matches_the_xmodem_check_value():
    # The standard CRC-16/XMODEM check: crc("123456789") = 0x31C3.
    assert crc16(b"123456789") == 0x31C3


def test_duty_packet_is_byte_exact(board):
    emu, port = board
    RoboClaw(port, 0x80).set_duty(1, -1000)
    # address 0x80, command 32, int16 -1000 = 0xFC18, then the CRC from the emulator's own
    # (independent, bitwise long-division) CRC-16/XMODEM.
    body = bytes([0x80, 32, 0xFC, 0x18])
    assert bytes(emu.received) == body + xmodem(body).to_bytes(2, "big")
    assert emu.duties[0x80] == [-1000, 0]


def test_coil_drivers_map_coils_to_board_channels_and_read_currents(board):
    emu, port = board
    boards = [RoboClaw(port, 0x80), RoboClaw(port, 0x81)]
    drivers = RoboClawCoilDrivers(boards, [(0, 1), (0, 2), (1, 1), (1, 2)])
    drivers.set_duties(np.array([32767, -16384, 0, 8192]))
    assert emu.duties == {0x80: [32767, -16384], 0x81: [0, 8192]}
    # emulated coil: I = duty/32767 * 27 V / 2.7 ohm, reported in 10 mA steps
    np.testing.assert_allclose(
        drivers.read_currents(), np.array([1.0, -0.5, 0.0, 0.25]) * 10.0, atol=0.01
    )
    drivers.stop()
    assert emu.duties == {0x80: [0, 0], 0x81: [0, 0]}


def test_supply_voltage_read(board):
    _, port = board
    assert RoboClaw(port, 0x80).read_main_battery() == pytest.approx(27.0)


def test_silent_board_raises_after_retries(board):
    emu, port = board
    emu.silent = True
    claw = RoboClaw(port, 0x80, retries=1)
    with pytest.raises(RoboClawError, match="no ACK"):
        claw.set_duty(2, 5)
    assert emu.received.count(bytes([0x80, 33])) == 2  # first try + one retry


def test_out_of_range_duty_and_mapping_are_refused(board):
    _, port = board
    with pytest.raises(ValueError, match="duty"):
        RoboClaw(port, 0x80).set_duty(1, 40000)
    with pytest.raises(ValueError, match="same driver channel"):
        RoboClawCoilDrivers([RoboClaw(port, 0x80)], [(0, 1), (0, 1)])
