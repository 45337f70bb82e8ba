"""What the page (GET /ui) asks besides /v1/stream: the paper's baselines at a state (POST /v1/schemes), the
missions (GET /v1/missions, GET /v1/missions/{name}) and a URDF read into an inline description
(POST /v1/robots/urdf). Thin: the computations are api/explain.py's, the library's underneath."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, Field

from allocator.missions import MISSIONS

from .. import explain
from ..errors import InputError
from ..models import BatchItem, RobotRef, _Strict
from ..service import RobotCache, resolve_robot
from ..settings import Settings, get_settings
from .common import errors, get_robots
from .robots import RobotNotFound

router = APIRouter(tags=["explain"])


class SchemesRequest(_Strict):
    """States at which to evaluate the paper's baselines (they ignore the limits)."""

    robot: RobotRef = Field(description="a preset name (GET /v1/robots) or an inline robot object")
    items: Annotated[list[BatchItem], Field(min_length=1)] = Field(description="states and wrenches (at most "
                                                                   "PCW_MAX_BATCH)")


class SchemeResult(BaseModel):
    equation: str = Field(description="the paper's equation")
    torques: list[float] = Field(description="m joint torques (N m), joint order; limits ignored. With a "
                                 "transmission the motor torques on the motors' statics C_m = G C (N m)")
    joint_torques: list[float] | None = Field(None, description="with a transmission: G^T tau_m (N m), joint order")
    wrench_residual: float = Field(description="||C^T tau - F||_inf (N, N m)")
    beyond_limits: list[int] = Field(description="per joint: -1 below the lower limit, +1 above the upper, 0 within")
    within_limits: bool
    limits: dict[str, list[float]] = Field(description="the robot's torque limits at this velocity (N m)")
    power: dict[str, float] | None = Field(None, description="exact output, loss, total (W), when the joint "
                                           "velocities are known")


class SchemesItem(BaseModel):
    scheme1: SchemeResult = Field(description="Scheme 1 (Eq. 28): minimum sum of tau_j^2")
    scheme2: SchemeResult = Field(description="Scheme 2 (Eq. 29): minimum sum of (tau_j / B_jj)^2")


class SchemesResponse(BaseModel):
    results: list[SchemesItem]


@router.post("/schemes", response_model=SchemesResponse, responses=errors(401, 413, 422),
             summary="The paper's baselines (Scheme 1, Eq. 28; Scheme 2, Eq. 29) at given states")
def schemes(req: SchemesRequest, robots: RobotCache = Depends(get_robots),
            settings: Settings = Depends(get_settings)) -> dict:
    if len(req.items) > settings.max_batch:
        raise InputError("items", f"at most {settings.max_batch} items per request, got {len(req.items)}")
    robot, _ = resolve_robot(robots, req.robot)
    return {"results": [explain.scheme_item(robot, item, k) for k, item in enumerate(req.items)]}


class MissionSummary(BaseModel):
    name: str
    title: str
    step: float = Field(description="sampling step (s)")
    com_height: float = Field(description="height of the robot's mass centre on this mission (m)")


class MissionsResponse(BaseModel):
    missions: list[MissionSummary]


@router.get("/missions", response_model=MissionsResponse, responses=errors(401), summary="Missions")
async def missions() -> dict:
    return {"missions": [{"name": m.name, "title": m.title, "step": m.step, "com_height": m.com_height}
                         for m in MISSIONS.values()]}


class MissionDetail(BaseModel):
    """A mission's steps (index k first in every array), on its robot."""

    name: str
    title: str
    step: float = Field(description="sampling step (s)")
    steps: int
    robot: dict[str, Any] = Field(description="the robot description it is driven with (paper-4pcw, the "
                                  "mission's mass-centre height)")
    mu: float = Field(description="the friction coefficient its slips are judged at (dimensionless)")
    time: list[float] = Field(description="sample times (s)")
    pose: list[list[float]] = Field(description="world (x, y, theta) (m, m, rad)")
    twist: list[list[float]] = Field(description="platform-frame (v_x, v_y, omega) (m/s, m/s, rad/s)")
    acceleration: list[list[float]] = Field(description="body-frame (a_x, a_y, omega_dot): circle traction's "
                                            "load transfer (m/s^2, rad/s^2)")
    steering: list[list[float]] = Field(description="caster angles (rad), from the caster ODE")
    joint_velocity: list[list[float]] = Field(description="qdot = C xdot (rad/s)")
    wrench: list[list[float]] = Field(description="required wrench F = Lambda xddot + mu (N, N, N m)")
    normal_forces: list[list[float]] = Field(description="N per wheel with load transfer (N)")


@router.get("/missions/{name}", response_model=MissionDetail, responses=errors(401, 404),
            summary="A mission's steps")
async def mission(name: str = Path(description="mission name", examples=sorted(MISSIONS))) -> dict:
    if name not in MISSIONS:
        raise RobotNotFound(f"unknown mission {name!r}; missions: {sorted(MISSIONS)}", field="name")
    return await run_in_threadpool(explain.mission_states, name)


class UrdfRequest(_Strict):
    urdf: Annotated[str, Field(strict=True, min_length=1)] = Field(description="the URDF's XML text")
    options: dict[str, Any] | None = Field(None, description="the side file's entries (motor and energy "
                                           "required; name, description, traction, friction, limits optional)")


class UrdfResponse(BaseModel):
    robot: dict[str, Any] = Field(description="the inline robot description (use it as `robot`)")


@router.post("/robots/urdf", response_model=UrdfResponse, responses=errors(401, 413, 422),
             summary="A URDF read into an inline robot description")
def robot_from_urdf(req: UrdfRequest) -> dict:
    return {"robot": explain.urdf_to_description(req.urdf, req.options)}
