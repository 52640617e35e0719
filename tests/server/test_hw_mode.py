"""The server on the hardware path: the soft rig's real drivers (I/O bridge, servo bus, pose
camera) talking to byte-level emulators; the e-stop reaches the bridge as its SAFE command."""

from __future__ import annotations

import time

import cv2
import numpy as np
from fastapi.testclient import TestClient

from server.app import create_app
from tests.hw.emulators import BridgeEmulator, STSEmulator
from tests.server.rig_double import VIEWER, auth, make_settings


def test_soft_rig_in_hw_mode_runs_its_loops_and_estops_the_bridge(tmp_path):
    video = str(tmp_path / "blank.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for _ in range(300):
        writer.write(np.full((48, 64, 3), 200, np.uint8))
    writer.release()
    bridge, bus = BridgeEmulator(), STSEmulator()
    try:
        s = make_settings(tmp_path)
        cfg = dict(s.config)
        cfg["hardware"] = {
            **cfg["hardware"],
            "soft": {
                **cfg["hardware"]["soft"],
                "bridge_port": bridge.path,
                "servo_port": bus.path,
                "pose_camera_source": video,
            },
        }
        s = s.model_copy(
            update={
                "config": cfg,
                "rigs": s.rigs.model_copy(update={"magnetic": "off", "soft": "hw"}),
            }
        )
        app = create_app(s, frontend_dir=None)
        with TestClient(app) as c:
            h = c.get("/api/health", headers=auth(VIEWER)).json()
            assert h["rigs"]["soft"]["mode"] == "hw" and h["rigs_off"] == ["magnetic"]
            rig = app.state.runtime.rigs["soft"]
            assert rig.loops["soft.pressure"].wait_cycles(10)
            st = c.get("/api/soft/state", headers=auth(VIEWER)).json()["state"]
            assert st["pressure"]["measured_kpa"] == [101.325, 101.325]  # the bridge's reading
            assert st["tip"] is None and st["backbone_mm"] is None  # no tag, no twin
            lease = c.post("/api/leases/soft", headers=auth()).json()["lease_id"]
            r = c.put("/api/soft/cc", headers=auth(lease=lease), json={"segments": [
                {"alpha_deg": 0, "theta_deg": 10, "length_mm": 283},
                {"alpha_deg": 90, "theta_deg": 10, "length_mm": 248}]})  # fmt: skip
            assert r.status_code == 200, r.text
            deadline = time.monotonic() + 5
            while bridge.steps == [0, 0, 0, 0] and time.monotonic() < deadline:
                time.sleep(0.02)
            assert bridge.steps == r.json()["c1_steps"]  # the slides got the C1 command
            e = c.post("/api/estop", json={"reason": "hw test"}, headers=auth(VIEWER))
            assert e.status_code == 200
            assert bridge.pumps == [0, 0] and bridge.vents == [1, 1]  # vent policy (default)
            assert 1 in bridge.safe_calls
    finally:
        bridge.close()
        bus.close()
