"""The soft arm's hardware behind its device protocols: slides and pneumatics on the I/O bridge,
winders on the STS3215 bus."""

from __future__ import annotations

import numpy as np

from server.hw.bridge import FLAG_OK, IOBridge
from server.hw.feetech import STSBus


class HwTendonMotors:
    """Implements ``TendonMotors``: C1 slides through the bridge, C2 winders on the servo bus.

    Parameters
    ----------
    bridge : IOBridge
    bus : STSBus
    servo_ids : list of int
        Bus ids of the four winders, tendon 1..4.
    slide_speed : int
        Stepper speed limit, steps/s.
    winder_speed : int
        Winder speed limit, counts/s.
    winder_zero : ndarray, shape (4,)
        Servo count at which each tendon is at its zero (calibrated) length.
    """

    def __init__(
        self,
        bridge: IOBridge,
        bus: STSBus,
        servo_ids: list[int],
        slide_speed: int,
        winder_speed: int,
        winder_zero: np.ndarray,
    ) -> None:
        if len(servo_ids) != 4:
            raise ValueError(f"expected 4 winder ids, got {servo_ids}")
        self.bridge, self.bus = bridge, bus
        self.servo_ids = list(servo_ids)
        self.slide_speed, self.winder_speed = int(slide_speed), int(winder_speed)
        self.winder_zero = np.asarray(winder_zero, dtype=int).reshape(4)

    def move_to(self, c1_steps: np.ndarray, c2_counts: np.ndarray) -> None:
        c1 = np.asarray(c1_steps, dtype=int).reshape(4)
        c2 = np.asarray(c2_counts, dtype=int).reshape(4)
        self.bridge.move_steppers(c1, self.slide_speed)
        self.bus.sync_move(self.servo_ids, c2 + self.winder_zero, self.winder_speed)

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        c1 = self.bridge.stepper_positions()
        c2 = np.array([self.bus.read_position(i) for i in self.servo_ids]) - self.winder_zero
        return c1, c2

    def stop(self) -> None:
        # Hold where they are: the slides halt, and each winder is re-targeted at its position.
        self.bridge.halt()
        here = np.array([self.bus.read_position(i) for i in self.servo_ids])
        self.bus.sync_move(self.servo_ids, here, self.winder_speed)


class HwPneumatics:
    """Implements ``Pneumatics`` on the bridge. A reading flagged at the sensor's range limit or
    failed is returned as NaN: it is not a measurement, and the pressure loop faults on it."""

    n_chambers = 2

    def __init__(self, bridge: IOBridge) -> None:
        self.bridge = bridge

    def read_pressures(self) -> np.ndarray:
        pressures, flags = self.bridge.pressures()
        return np.where(flags == FLAG_OK, pressures, np.nan)

    def actuate(self, pump: np.ndarray, vent: np.ndarray) -> None:
        pump = np.asarray(pump, dtype=float)
        if pump.shape != (2,) or not np.all(np.isfinite(pump)):
            raise ValueError(f"pump duties must be 2 finite values, got {pump}")
        self.bridge.pneumatics(pump, np.asarray(vent, dtype=bool))

    def safe(self, vent: bool) -> None:
        self.bridge.safe(vent)
