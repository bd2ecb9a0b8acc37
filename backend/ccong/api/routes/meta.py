"""GET /api/v1/meta: the lists the dashboard offers (control kinds with their settings, measures, file
formats, figures, the constraints a sweep can vary), read from the engine's registries
(``services.meta``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ccong.api.deps import AgencyDep
from ccong.api.schemas.meta import MetaOut
from ccong.api.services.meta import meta

router = APIRouter(tags=["meta"])


@router.get("/meta", response_model=MetaOut,
            summary="What the service offers: controls, measures, formats, figures, constraints, fidelities",
            description="The engine's registries: each control kind with its settings (the form's fields), each "
            "measure (the objective's choices), the corridor, array and source file formats, the analysis "
            "figures, every setting a constraint sweep can vary, and the fidelities of an analysis (the full MPC "
            "and the screening estimate with its stated error).")
def get_meta(agency_id: AgencyDep) -> dict[str, Any]:
    return meta().model_dump()
