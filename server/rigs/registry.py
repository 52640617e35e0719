"""Build the rigs the configuration asks for: the simulated twins (default) or the hardware.

``[server.rigs] magnetic / soft`` is ``"sim"``, ``"hw"`` or ``"off"``. Hardware opens the
connections of ``hardware.toml``; if a port or camera cannot be opened the server refuses to
start with that reason — it never falls back to the simulation silently. Both twins run on a
:class:`~server.clock.WallClock` (real time) in the server, each in its own process by default
(``[server.rigs] twin_process``; :mod:`server.sim.twin_process`), as hardware would be.
"""

from __future__ import annotations

from typing import Any

from server.clock import WallClock
from server.events import EventLog
from server.rigs.base import Rig
from server.settings import Settings
from server.store import RunStore


class RigConfigError(RuntimeError):
    """A rig that the configuration asks for cannot be built, with the reason."""


def _start_twin(builder: Any, settings: Settings, clock: WallClock) -> Any:
    from server.sim.twin_process import TwinError

    try:
        return builder(
            settings.config,
            settings.rigs.seed,
            clock,
            nice=settings.rigs.twin_nice,
            rt_priority=settings.rigs.twin_rt_priority or None,
        )
    except TwinError as exc:
        raise RigConfigError(f"the simulated twin did not start: {exc}") from exc


def _magnetic_devices(settings: Settings, clock: WallClock) -> Any:
    cfg, mode = settings.config, settings.rigs.magnetic
    if mode == "sim":
        if settings.rigs.twin_process:
            from server.sim.magnetic.remote import remote_magnetic_devices

            return _start_twin(remote_magnetic_devices, settings, clock)
        from server.sim.magnetic.plant import sim_magnetic_devices

        return sim_magnetic_devices(cfg, settings.rigs.seed, clock)
    try:
        from server.hw.devices import hw_magnetic_devices
    except ImportError as exc:
        raise RigConfigError(
            f"magnetic rig mode 'hw': no hardware drivers available ({exc})"
        ) from exc
    try:
        return hw_magnetic_devices(cfg["hardware"]["magnetic"], clock)
    except (OSError, KeyError, ValueError) as exc:
        raise RigConfigError(
            f"magnetic rig mode 'hw': cannot open the hardware ({exc}); check "
            "[hardware.magnetic] or run the twin with [server.rigs] magnetic = 'sim'"
        ) from exc


def _soft_devices(settings: Settings, clock: WallClock) -> Any:
    cfg, mode = settings.config, settings.rigs.soft
    if mode == "sim":
        if settings.rigs.twin_process:
            from server.sim.soft.remote import remote_soft_devices

            return _start_twin(remote_soft_devices, settings, clock)
        from server.sim.soft.arm import sim_soft_devices

        return sim_soft_devices(cfg, settings.rigs.seed, clock)
    try:
        from server.hw.devices import hw_soft_devices
    except ImportError as exc:
        raise RigConfigError(f"soft rig mode 'hw': no hardware drivers available ({exc})") from exc
    try:
        return hw_soft_devices(cfg["hardware"]["soft"], clock)
    except (OSError, KeyError, ValueError) as exc:
        raise RigConfigError(
            f"soft rig mode 'hw': cannot open the hardware ({exc}); check [hardware.soft] "
            "or run the twin with [server.rigs] soft = 'sim'"
        ) from exc


def build_magnetic(settings: Settings, store: RunStore, events: EventLog) -> Rig:
    from server.rigs.magnetic_rig import MagneticRig

    r = settings.rigs
    devices = _magnetic_devices(settings, WallClock())
    rate = (
        float(settings.config["magnetic_sim"]["camera"]["fps"])
        if devices.mode == "sim"
        else r.magnetic_rate_hz
    )
    return MagneticRig(
        devices,
        settings.config,
        models=list(r.magnetic_models),
        default_model=r.magnetic_model,
        nominal_rate_hz=rate,
        store=store,
        events=events,
        config_hash=settings.config_hash,
        seed=r.seed if devices.mode == "sim" else None,
    )


def build_soft(settings: Settings, store: RunStore, events: EventLog) -> Rig:
    from server.rigs.soft_rig import SoftRig

    r = settings.rigs
    devices = _soft_devices(settings, WallClock())
    rate = (
        float(settings.config["soft_sim"]["camera"]["rate_hz"])
        if devices.mode == "sim"
        else r.soft_pose_rate_hz
    )
    return SoftRig(
        devices,
        settings.config,
        pose_rate_hz=rate,
        point_period_s=r.soft_point_period_s,
        settle_s=r.soft_settle_s,
        checkpoint_dir=r.soft_checkpoint_dir,
        ik_tolerance_m=r.soft_ik_tolerance_m,
        safe_vent=settings.estop.soft_valves == "vent",
        store=store,
        events=events,
        config_hash=settings.config_hash,
        seed=r.seed if devices.mode == "sim" else None,
    )


BUILDERS = {"magnetic": build_magnetic, "soft": build_soft}


def build_rigs(settings: Settings, store: RunStore, events: EventLog) -> dict[str, Rig]:
    """The rigs whose mode is not "off", by name: each in its own process
    (:class:`~server.rigs.rig_process.RemoteRig`) when ``[server.rigs] rig_process``, else here."""
    wanted = [n for n in BUILDERS if getattr(settings.rigs, n) != "off"]
    if not settings.rigs.rig_process:
        return {n: BUILDERS[n](settings, store, events) for n in wanted}
    from server.rigs.rig_process import RemoteRig

    # Start every child first, then wait: the rigs build (field tables, twins) in parallel.
    remotes = {n: RemoteRig(n, settings, store, events) for n in wanted}
    try:
        for remote in remotes.values():
            remote.wait_ready()
    except BaseException:
        for remote in remotes.values():
            remote.terminate()
        raise
    return remotes  # type: ignore[return-value]  # RemoteRig stands in for Rig
