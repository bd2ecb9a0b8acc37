"""Controls as declared data: what an intervention acts on, its variables, bounds and how it is drawn.

A control kind (:class:`ccong.interventions.base.ControlKind`) says which model input it feeds
(``model.metanet.SPEED_LIMIT`` enters the speed equation's desired speed, ``RAMP_RATE`` a metered ramp's
served flow in the density equation), how many variables it has per step, their bounds under the
analysis options, its no-control value, the constant plans of the warm-start cascade, and the result
field and figure that show it. The window NLP, the cascade, the constraints, the results and the figures
loop over the kinds an analysis selects (``AnalysisOptions.interventions``).

Adding a control: write its module beside these two (a ``ControlKind`` with its options model, its
availability check, its labels and its settings), register it in ``CONTROLS``, and, if its input is new,
read that input in ``model.metanet.step``. Nothing else names a kind: ``AnalysisOptions`` gains a field
for its options, the CLI its flags, the sweeps and figures its settings, the solver's cache key its
options, the window NLP its entry (``optimize.window_controls.ENTRIES``), and the dashboard all of it
through ``GET /api/v1/meta``. ``docs/engine.md`` has the recipe.
"""

from __future__ import annotations

from ccong.interventions.base import ControlKind, ControlOption
from ccong.interventions.ramp_metering import RAMP_METERING
from ccong.interventions.speed_limits import SPEED_LIMITS
from ccong.model.metanet import Params

#: every control kind, by its key (the ``interventions`` names)
CONTROLS: dict[str, ControlKind] = {c.key: c for c in (SPEED_LIMITS, RAMP_METERING)}
#: other names users write for the same kinds
ALIASES = {alias: c.key for c in CONTROLS.values() for alias in c.aliases}


def control_kind(name: str) -> ControlKind:
    key = ALIASES.get(name.strip().lower(), name.strip().lower())
    if key not in CONTROLS:
        meanings = ", ".join(f"{c.key} = {c.phrase}" for c in CONTROLS.values())
        raise ValueError(f"intervention {name!r} is unknown; use one of {', '.join(CONTROLS)} "
                         f"({meanings}), e.g. {','.join(CONTROLS)}")
    return CONTROLS[key]


def interventions_of(names: list[str] | tuple[str, ...]) -> list[ControlKind]:
    """The selected kinds in registry order (so plans and variables are laid out the same every run)."""
    chosen = {control_kind(n).key for n in names}
    if not chosen:
        raise ValueError(f"interventions is empty; choose {', '.join(CONTROLS)} or several ({','.join(CONTROLS)})")
    return [c for key, c in CONTROLS.items() if key in chosen]


def unavailable(names: list[str] | tuple[str, ...], p: Params) -> list[tuple[ControlKind, str]]:
    """The selected kinds a corridor cannot carry, each with what to set (its ``unavailable``), in
    registry order: the engine, the CLI and the API refuse the first with their own wording around it."""
    return [(c, f"interventions includes {c.key} ({c.phrase}) but {c.unavailable}")
            for c in interventions_of(names) if not c.available(p)]


__all__ = ["ALIASES", "CONTROLS", "ControlKind", "ControlOption", "RAMP_METERING", "SPEED_LIMITS", "control_kind",
           "interventions_of", "unavailable"]
