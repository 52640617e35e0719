"""E-stop: any authenticated caller (viewer included) may press it; only an operator resets it."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body

from server.api.deps import OperatorDep, RuntimeDep, ViewerDep
from server.api.models import EStopIn, EStopOut

router = APIRouter(prefix="/estop", tags=["estop"])


@router.post("", response_model=EStopOut, summary="Stop both rigs now (latched)")
def press(
    runtime: RuntimeDep, who: ViewerDep, body: Annotated[EStopIn | None, Body()] = None
) -> dict[str, Any]:
    reason = body.reason if body is not None else "e-stop"
    return runtime.estop.trigger(reason, source=who.role)


@router.post("/reset", response_model=EStopOut, summary="Unlatch the e-stop (operator)")
def reset(runtime: RuntimeDep, who: OperatorDep) -> dict[str, Any]:
    return runtime.estop.reset(source=who.role)


@router.get("", response_model=EStopOut, summary="E-stop state")
async def state(runtime: RuntimeDep, _who: ViewerDep) -> dict[str, Any]:
    return runtime.estop.status()
