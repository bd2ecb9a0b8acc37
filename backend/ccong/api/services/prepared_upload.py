"""Uploads made ready to store in the upload process, so that the API's process only writes them.

The parse and validation of a large corridor or scenario upload already ran in the upload process
(``ccong.api.http.offload``). What the API's own interpreter still did per upload, 0.3-0.5 s of CPU in one
or two uninterruptible calls each, was the database's JSON encoding of the scenario (3 MB), its NUL check,
the unpickling of the validated scenario's series and the stored scenario's checks and warnings; every read
that arrived meanwhile waited for them (the load bench's read p99). The functions here run in the upload
process and give back a :class:`PreparedScenario`: the figures the answer needs and the scenario's JSON
text (``ccong.db.encoded``), never the series as Python objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ccong.api.schemas.corridors import CorridorIn, ScenarioOut
from ccong.api.services import corridors as corridor_service
from ccong.api.services import limits
from ccong.db.encoded import EncodedJSON
from ccong.db.models import ScenarioRow
from ccong.db.repo import Repo
from ccong.scenario import Scenario
from ccong.settings import Settings


@dataclass(frozen=True)
class PreparedScenario:
    """A scenario validated and checked against the service's limits, as the database stores it."""

    name: str
    steps: int
    step_s: float
    n_segments: int
    body: EncodedJSON
    warnings: list[str] = field(default_factory=list)


def prepare(scenario: Scenario, settings: Settings, warnings: bool = False) -> PreparedScenario:
    """The stored form of ``scenario`` (in the upload process); its limits checked, its warnings listed when
    the answer shows them."""
    limits.check_scenario(settings, scenario)
    return PreparedScenario(scenario.name, scenario.steps, scenario.step_s, scenario.n_segments,
                            EncodedJSON(scenario.model_dump(mode="json")),
                            corridor_service.scenario_warnings(scenario) if warnings else [])


def _prepared_corridor(corridor: CorridorIn, scenario: Scenario | None,
                       settings: Settings) -> tuple[CorridorIn, PreparedScenario | None]:
    limits.check_segments(settings, len(corridor.segments))
    return corridor, None if scenario is None else prepare(scenario, settings)


def corridor_from_csv(segments_name: str, segments: bytes, series_name: str | None, series: bytes | None,
                      settings: Settings) -> tuple[CorridorIn, PreparedScenario | None]:
    """:func:`ccong.api.services.corridors.corridor_from_csv`, ready to store."""
    corridor, scenario = corridor_service.corridor_from_csv(segments_name, segments, series_name, series,
                                                    settings.max_segments)
    return _prepared_corridor(corridor, scenario, settings)


def corridor_from_json(data: bytes, what: str, settings: Settings) -> tuple[CorridorIn, PreparedScenario | None]:
    """:func:`ccong.api.services.corridors.corridor_from_json`, ready to store."""
    corridor, scenario = corridor_service.corridor_from_json(data, what, settings.max_segments)
    return _prepared_corridor(corridor, scenario, settings)


def scenario_from_json(definition: dict[str, Any], corridor_name: str, data: bytes,
                       settings: Settings) -> PreparedScenario:
    """:func:`ccong.api.services.corridors.scenario_from_json`, ready to store, with the warnings its answer shows."""
    return prepare(corridor_service.scenario_from_json(definition, corridor_name, data), settings, warnings=True)


def store_scenario(repo: Repo, prepared: PreparedScenario, source: str, corridor_id: str) -> ScenarioRow:
    """The scenario's row, in the caller's transaction (read what the answer needs before the commit: a
    committed row reloads its body when read)."""
    return repo.add_scenario(prepared.name, source, prepared.body, corridor_id)


def scenario_out(row: ScenarioRow, prepared: PreparedScenario) -> dict[str, Any]:
    """:func:`ccong.api.services.corridors.scenario_out` of a row just stored, from the prepared figures: reading the
    row's body back would decode and validate the 3 MB scenario in the API's process again."""
    return ScenarioOut(id=row.id, corridor_id=row.corridor_id, name=row.name, source=row.source,
                       steps=prepared.steps, step_s=prepared.step_s, n_segments=prepared.n_segments,
                       created_at=row.created_at, warnings=prepared.warnings).model_dump(mode="json")
