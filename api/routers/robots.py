"""GET /v1/robots and GET /v1/robots/{name}: the preset robots and their full parameters."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Path

from ..errors import ServiceError
from ..models import RobotDetail, RobotsResponse, RobotSummary
from ..service import RobotCache
from .common import errors, get_robots

router = APIRouter(tags=["robots"])


class RobotNotFound(ServiceError):
    status_code = 404
    kind = "not_found"


@router.get("/robots", response_model=RobotsResponse, responses=errors(401), summary="Preset robots")
def list_robots(robots: RobotCache = Depends(get_robots)) -> RobotsResponse:
    return RobotsResponse(robots=[RobotSummary(name=name, description=r.description.get("description", ""),
                                               wheels=r.n, joints=r.m)
                                  for name, r in sorted(robots.robots.items())])


@router.get("/robots/{name}", response_model=RobotDetail, responses=errors(401, 404),
            summary="A preset robot with every parameter")
def get_robot(name: str = Path(description="preset name", examples=["paper-4pcw"]),
              robots: RobotCache = Depends(get_robots)) -> RobotDetail:
    robot = robots.robots.get(name)
    if robot is None:
        raise RobotNotFound(f"unknown robot {name!r}; presets: {sorted(robots.robots)}", field="name")
    d = robot.to_description()
    lo, up = robot.torque_limits()
    return RobotDetail(**d, rest_limits={"lower": lo.tolist(), "upper": up.tolist()},
                       total_mass=robot.total_mass)
