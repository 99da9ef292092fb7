"""The schema of a monitoring study's ``[monitoring]`` table (docs/deformation.md, "A
rendered monitoring study"): which ``[[deformation]]`` moves in epoch 2 and by how many
times its minimum detectable deformation, the congruency test's level and variance, and
the two epochs' render seeds."""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import Field

from kembla.adjust.congruency import VARIANCE_MODES
from kembla.adjust.errors import InputError
from kembla.adjust.schema import Positive, Table, Text, choice, nearest, number, problem, validate, value_type

#: the default reach of the plates a rigid group's targets move on, in target diameters
PATCH_REACH_DIAMETERS = 1.0


def _two_seeds(v):
    """[epoch 1, epoch 2]: two different whole numbers >= 0."""
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0
                                                        for x in v)):
        raise problem("must be [epoch 1, epoch 2], two whole numbers >= 0", v)
    if v[0] == v[1]:
        raise problem("must be two different seeds (the epochs' photographs have independent noise)", v)
    return [int(x) for x in v]


class MonitoringTable(Table):
    model: Text = Field(description="the [[deformation]] whose shape moves in epoch 2")
    k: number(0, lo_open=False) = Field(2.0, description="epoch 2's deformation is k x the model's d_min from the "
                                                         "design's pre-analysis (0: nothing moves)")
    alpha: number(0, 0.5) = Field(None, description="the level of the congruency tests (default [sensitivity] "
                                                    "alpha)")
    variance: choice(VARIANCE_MODES) = Field(None, description="pooled: F test with both epochs' sigma0; a_priori: "
                                                               "chi-square test (default [sensitivity] variance)")
    seeds: value_type(list, _two_seeds, "[epoch 1, epoch 2], two different whole numbers >= 0") = Field(
        None, description="the epochs' render seeds (default [render] seed and one more)")
    patch_reach: Positive = Field(PATCH_REACH_DIAMETERS, description="a rigid group's targets move on plates of "
                                                                     "this radius, in target diameters (> 0.5)")


class MonitoringSections(Table):
    """The ``[monitoring]`` table of a study file (the rest is the design and ``[render]``)."""

    SECTIONS = True
    monitoring: MonitoringTable


@dataclass(frozen=True)
class MonitoringOptions:
    """``[monitoring]`` with its defaults filled in from the design and ``[render]``."""

    model: str
    k: float
    alpha: float
    variance: str
    seeds: tuple
    patch_reach: float


def is_monitoring_study(doc: dict) -> bool:
    """A study file with a ``[monitoring]`` table is a two-epoch monitoring study."""
    return "monitoring" in doc


def monitoring_options(path, doc: dict, design, render_seed: int) -> MonitoringOptions:
    """``[monitoring]`` of a parsed study file, validated; ``design``'s ``[[deformation]]``
    names the models and its ``[sensitivity]`` gives the default level and variance."""
    t = validate(MonitoringSections, {"monitoring": doc.get("monitoring")}, str(path)).monitoring
    names = [m.name for m in design.deformations]
    if t.model not in names:
        near = nearest(t.model, names) if names else None
        hint = f"did you mean '{near}'?" if near else ("known: " + ", ".join(names) if names else
                                                         "the file has no [[deformation]]")
        raise InputError(f"{path}: [monitoring] field 'model': unknown deformation '{t.model}' ({hint})")
    if t.patch_reach <= 0.5:
        raise InputError(f"{path}: [monitoring] field 'patch_reach': must be above 0.5 target diameters (a plate "
                         f"must hold its target's disc), got {t.patch_reach!r}")
    s = design.sensitivity
    for key, given, design_value in (("alpha", t.alpha, s.alpha), ("variance", t.variance, s.variance)):
        if given is not None and given != design_value:   # d_min is computed at [sensitivity]'s: one value
            raise InputError(f"{path}: [monitoring] field '{key}': {given!r} differs from [sensitivity] {key} "
                             f"{design_value!r}, at which d_min is computed; give it once, in [sensitivity]")
    seeds = tuple(t.seeds) if t.seeds is not None else (int(render_seed), int(render_seed) + 1)
    return MonitoringOptions(t.model, t.k, s.alpha if t.alpha is None else t.alpha,
                             s.variance if t.variance is None else t.variance, seeds, t.patch_reach)
