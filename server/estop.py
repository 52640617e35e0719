"""The emergency stop: one call puts every rig in its safe state and latches until reset.

Safe states: the magnetic rig's coils at zero current (drivers at zero duty), the soft arm's pumps
off with its valves vented or held (``[server.estop] soft_valves``) and its motors stopped. A run in
progress on any rig is stored with outcome "estop". While latched, the rigs' loops keep sensing (the
live state still streams) but never actuate, and every command that would move a rig is refused.
Any authenticated caller may trigger it; resetting needs an operator.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from server.events import EventLog
from server.rigs.base import Rig


class EStop:
    """The station's e-stop over a set of rigs."""

    def __init__(self, rigs: dict[str, Rig], events: EventLog) -> None:
        self._rigs = rigs
        self._events = events
        self._lock = threading.Lock()
        self.latched = False
        self.reason: str | None = None
        self.since_unix_s: float | None = None
        self.source: str | None = None

    def trigger(self, reason: str, source: str) -> dict[str, Any]:
        """Every rig safe and latched; returns the status with the runs it ended."""
        ended: dict[str, int | None] = {}
        errors: dict[str, str] = {}
        with self._lock:
            self.latched = True
            if self.since_unix_s is None:
                self.since_unix_s = time.time()
                self.reason = reason
                self.source = source
            # Every rig safe first (immediate), then the slower bookkeeping of each.
            for phase in ("now", "settle"):
                for name, rig in self._rigs.items():
                    if name in errors:
                        continue
                    try:
                        if phase == "now":
                            rig.estop_now(reason)
                        else:
                            ended[name] = rig.estop_settle(reason)
                    except Exception as exc:  # one rig failing must not keep the other live
                        errors[name] = f"{type(exc).__name__}: {exc}"
                        try:
                            rig.safe()
                        except Exception as exc2:
                            errors[name] += f"; safe state failed: {exc2!r}"
        self._events.emit(
            "error" if errors else "warning",
            "estop",
            f"E-STOP by {source}: {reason}",
            ended_runs=ended,
            errors=errors,
        )
        return {**self.status(), "ended_runs": ended, "errors": errors}

    def reset(self, source: str) -> dict[str, Any]:
        """Unlatch every rig (no run resumes)."""
        with self._lock:
            for rig in self._rigs.values():
                rig.reset_estop()
            self.latched = False
            self.reason = None
            self.since_unix_s = None
            self.source = None
        self._events.emit("info", "estop", f"e-stop reset by {source}")
        return self.status()

    def status(self) -> dict[str, Any]:
        return {
            "latched": self.latched,
            "reason": self.reason,
            "since_unix_s": self.since_unix_s,
            "source": self.source,
            "rigs": {name: rig.latched for name, rig in self._rigs.items()},
        }
