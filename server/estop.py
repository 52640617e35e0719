"""The emergency stop: one call puts every rig in its safe state and latches until reset.

Safe states: the magnetic rig's coils at zero current (drivers at zero duty), the soft arm's pumps
off with its valves vented or held (``soft_control.toml`` ``[pressure] safe_state``) and its
motors stopped. A run in progress on any rig is stored with outcome "estop". While latched, the
rigs' loops keep sensing (the live state still streams) but never actuate, and every command that
would move a rig is refused.
Any authenticated caller may trigger it; resetting needs an operator.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from server.events import EventLog
from server.rigs.base import Rig


class EStop:
    """The station's e-stop over a set of rigs."""

    def __init__(
        self, rigs: dict[str, Rig], events: EventLog, phase_timeout_s: float = 5.0
    ) -> None:
        self._rigs = rigs
        self._events = events
        self.phase_timeout_s = float(phase_timeout_s)  # > the proxies' FAST_TIMEOUT_S
        self._lock = threading.Lock()
        self.latched = False
        self.reason: str | None = None
        self.since_unix_s: float | None = None
        self.source: str | None = None

    def trigger(self, reason: str, source: str) -> dict[str, Any]:
        """Every rig safe and latched; returns the status with the runs it ended.

        The rigs are handled in parallel, each on a thread of its own, so one rig that is slow or
        hung never delays another's safe state: first every rig's immediate phase (latch, hold,
        actuators safe), then every rig's settling phase (run ended, safe again after the last
        live cycle). A rig that has not answered a phase within ``phase_timeout_s`` is reported
        in ``errors`` (a rig in its own process that cannot answer is killed by its proxy, so its
        devices' watchdogs stop the actuators).
        """
        ended: dict[str, int | None] = {}
        errors: dict[str, str] = {}
        with self._lock:
            self.latched = True
            if self.since_unix_s is None:
                self.since_unix_s = time.time()
                self.reason = reason
                self.source = source
            self._in_parallel(lambda rig: rig.estop_now(reason), errors)
            self._in_parallel(lambda rig: rig.estop_settle(reason), errors, ended)
        self._events.emit(
            "error" if errors else "warning",
            "estop",
            f"E-STOP by {source}: {reason}",
            ended_runs=ended,
            errors=errors,
        )
        return {**self.status(), "ended_runs": ended, "errors": errors}

    def _in_parallel(
        self,
        phase: Callable[[Rig], Any],
        errors: dict[str, str],
        results: dict[str, Any] | None = None,
    ) -> None:
        """``phase(rig)`` for every rig not yet in ``errors``, concurrently, within the timeout."""

        def one(name: str, rig: Rig) -> None:
            try:
                value = phase(rig)
                if results is not None:
                    results[name] = value
            except Exception as exc:  # one rig failing must not keep the other live
                message = f"{type(exc).__name__}: {exc}"
                try:
                    rig.safe()
                except Exception as exc2:
                    message += f"; safe state failed: {exc2!r}"
                errors[name] = message

        threads = {
            name: threading.Thread(target=one, args=(name, rig), name=f"estop-{name}", daemon=True)
            for name, rig in self._rigs.items()
            if name not in errors
        }
        for t in threads.values():
            t.start()
        deadline = time.monotonic() + self.phase_timeout_s
        for name, t in threads.items():
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                errors[name] = f"no answer within {self.phase_timeout_s:g} s"

    def reset(self, source: str) -> dict[str, Any]:
        """Unlatch every rig that can be (no run resumes). A rig that cannot (e.g. its process
        is gone) is reported in ``errors``; the station stays latched while any rig is."""
        errors: dict[str, str] = {}
        with self._lock:
            for name, rig in self._rigs.items():
                try:
                    rig.reset_estop()
                except Exception as exc:
                    errors[name] = f"{type(exc).__name__}: {exc}"
            self.latched = any(rig.latched for rig in self._rigs.values())
            if not self.latched:
                self.reason = None
                self.since_unix_s = None
                self.source = None
        if errors:
            self._events.emit(
                "error", "estop", f"e-stop reset by {source} failed on {', '.join(errors)}",
                errors=errors,
            )  # fmt: skip
        else:
            self._events.emit("info", "estop", f"e-stop reset by {source}")
        return {**self.status(), "errors": errors}

    def status(self) -> dict[str, Any]:
        return {
            "latched": self.latched,
            "reason": self.reason,
            "since_unix_s": self.since_unix_s,
            "source": self.source,
            "rigs": {name: rig.latched for name, rig in self._rigs.items()},
        }
