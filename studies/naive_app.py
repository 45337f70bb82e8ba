"""What a user writes in ten lines to serve allocate() over HTTP: the reference of `http_vs_naive_fastapi`
(studies/bench_http.py), served by the same uvicorn settings as the service. Not part of the service."""

from fastapi import FastAPI
from pydantic import BaseModel

from allocator import allocate

app = FastAPI()


class Request(BaseModel):
    robot: str
    state: dict
    wrench: list[float]
    criterion: str = "energy"
    backend: str = "dual"


@app.get("/healthz")
def healthz() -> dict:
    return {"status": "ok"}


@app.post("/v1/allocate")
def allocate_endpoint(req: Request) -> dict:
    r = allocate(req.robot, steering=req.state["steering"], wrench=req.wrench,
                 joint_velocity=req.state.get("joint_velocity"), criterion=req.criterion, backend=req.backend)
    return {"torques": r.torques.tolist(), "status": r.status, "objective": r.objective,
            "wrench_residual": r.wrench_residual, "joint_saturation": r.joint_saturation.tolist()}
