"""The station's e-stop over several rigs: one hung rig never delays another's safe state, and a
reset that fails on one rig says so and leaves the station latched while any rig is."""

from __future__ import annotations

import threading

import pytest

from server.estop import EStop
from server.events import EventLog
from server.store import RunStore
from tests.server.rig_double import CountingRig


class JammedRig(CountingRig):
    """Its safe state hangs until released, like a device write that does not return."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.release_safe = threading.Event()

    def safe(self):
        self.release_safe.wait()
        super().safe()


class ResetRefusingRig(CountingRig):
    def reset_estop(self):
        raise RuntimeError("its process is not running")


@pytest.fixture
def store(tmp_path):
    s = RunStore(tmp_path / "runs.db", flush_interval_s=0.05)
    yield s
    s.close()


def _rigs(store, events, **kinds):
    rigs = {name: cls(name, store, events) for name, cls in kinds.items()}
    for rig in rigs.values():
        rig.start()
    return rigs


def test_a_hung_rig_does_not_delay_the_others_safe_state(store):
    events = EventLog(100)
    rigs = _rigs(store, events, jammed=JammedRig, good=CountingRig)
    try:
        rigs["good"].energised = True
        out = EStop(rigs, events, phase_timeout_s=0.5).trigger("test", source="viewer")
        # the jammed rig comes first and never answered; the good one is safe all the same
        assert out["errors"] == {"jammed": "no answer within 0.5 s"}
        good = rigs["good"]
        assert good.latched and good.safe_confirmed and not good.energised
        assert good.safe_calls >= 2  # both phases made it safe
        assert out["latched"]
        logged, _ = events.since(0)
        assert logged[-1]["level"] == "error" and "jammed" in logged[-1]["data"]["errors"]
    finally:
        rigs["jammed"].release_safe.set()
        for rig in rigs.values():
            rig.stop()


def test_a_reset_that_fails_on_one_rig_is_reported_and_the_station_stays_latched(store):
    events = EventLog(100)
    rigs = _rigs(store, events, refusing=ResetRefusingRig, good=CountingRig)
    try:
        estop = EStop(rigs, events)
        assert estop.trigger("test", source="viewer")["errors"] == {}
        out = estop.reset(source="operator")
        assert out["errors"] == {"refusing": "RuntimeError: its process is not running"}
        assert not rigs["good"].latched  # the rig that could be reset was
        assert rigs["refusing"].latched and out["latched"] and estop.reason == "test"
        logged, _ = events.since(0)
        assert logged[-1]["level"] == "error" and "failed on refusing" in logged[-1]["message"]
    finally:
        for rig in rigs.values():
            rig.stop()
