"""Models: the model in use, the shipped ones, and those fitted from runs (``POST /models``)."""

from __future__ import annotations

from fastapi import APIRouter

from br2lab.service.deps import AUTH, GET, LabDep, replies
from br2lab.service.schemas import ModelCard, ModelName, ModelRequest

router = APIRouter(tags=["models"])


@router.get("/models", response_model=list[ModelCard], responses=GET)
def list_models(lab: LabDep):
    """Every model the service can plan with: its parameters with units, provenance and
    hash, a fit's report (without its residuals); ``in_use`` marks the service's own."""
    return lab.model_cards()


@router.get("/models/{name}", response_model=ModelCard, responses=replies(404, 503))
def get_model(name: ModelName, lab: LabDep):
    """One model, a fit's residuals per point included."""
    return lab.model_card(name)


@router.post("/models", status_code=201, response_model=ModelCard, dependencies=AUTH,
             responses=replies(401, 403, 404, 409, 413, 503))
def fit_model(body: ModelRequest, lab: LabDep):
    """Fit a model to the measured tips of runs (least squares on the rod model, in a worker)
    and keep it under its new name: parameters with their sd, training and k-fold held-out
    rms, points, the base model, the runs. 422 naming the field for too few or degenerate
    points or a fit that does not converge (nothing is kept); 409 if the name exists."""
    fitted = lab.fit_model(name=body.name, runs=body.runs, params=body.fit,
                           pressures=body.pressures, folds=body.folds, base=body.base,
                           acknowledge=body.acknowledge)
    return lab.model_card(fitted.name)
