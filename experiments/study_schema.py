"""The schema of a study file's ``[study]`` and ``[measure]`` sections (docs/study.md):
the options of the verification loop, with the defaults of
``experiments.study_file.STUDY_FIELDS``, and the measurement tables of a measure file
without an identification source (``measure.measure_schema``)."""

from __future__ import annotations

from pydantic import Field, field_validator

from kembla.adjust.schema import (Bool, Count, NonNegative, Table, choice, names_from, number, problem, validate,
                                  value_type)
from kembla.measure.measure_schema import MeasureOptionsTables

from .study_file import STUDY_FIELDS
from .triangulation import METHODS as AERIAL_METHODS


def _blunder_sizes(v):
    """[smallest, largest] in px, 0 < smallest <= largest."""
    if not (isinstance(v, list) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) < float("inf") for x in v)
            and 0 < v[0] <= v[1]):
        raise problem("must be [smallest, largest] in px, 0 < smallest <= largest", v)
    return [float(x) for x in v]


class StudyTable(Table):
    initial_camera: choice(("nominal", "truth")) = Field(
        STUDY_FIELDS["initial_camera"],
        description="nominal: the design's c, xp, yp and zero distortion; truth: the true camera")
    approximation_sigma: NonNegative = Field(
        STUDY_FIELDS["approximation_sigma"],
        description="object units: jitter of the approximate coordinates (default exact)")
    station_sigma: NonNegative = Field(
        STUDY_FIELDS["station_sigma"], description="object units: displacement of the approximate stations "
        "(default 1 % of the median distance to the targets)")
    attitude_sigma_deg: number(0, 90, lo_open=False) = Field(
        STUDY_FIELDS["attitude_sigma_deg"], description="degrees: their turn about each axis (seeded)")
    space: choice(("image", "corrected")) = Field(STUDY_FIELDS["space"], description="the adjustment's residual space")
    compare_eccentricity_correction: Bool = Field(
        STUDY_FIELDS["compare_eccentricity_correction"],
        description="measure and adjust again with the correction switched")
    draws: Count = Field(STUDY_FIELDS["draws"], description="Monte Carlo draws when --draws is not given",
                         json_schema_extra={"accepts": "0, or a whole number >= 2"})
    redraw_render: Bool = Field(
        STUDY_FIELDS["redraw_render"], description="every draw renders anew with its own sampler seed")
    reject_blunders: Bool = Field(
        STUDY_FIELDS["reject_blunders"], description="data snooping with automatic rejection")
    alpha: number(0, 0.5) = Field(STUDY_FIELDS["alpha"], description="the level of each coordinate's test")
    inject_blunders: Count = Field(
        STUDY_FIELDS["inject_blunders"], description="displace this many measured observations (seeded)")
    blunder_px: value_type(list, _blunder_sizes, "[smallest, largest] in px") = Field(
        STUDY_FIELDS["blunder_px"], description="by this much, in a random direction")
    aerial_methods: names_from(AERIAL_METHODS, "method") = Field(
        STUDY_FIELDS["aerial_methods"], description="also adjust the measured photographs by these aerial "
        "triangulation methods, each against the truth (docs/aerial.md)")

    @field_validator("draws")
    @classmethod
    def _not_one_draw(cls, v):
        """One draw has no spread: its variance and false-alarm rate mean nothing."""
        if v == 1:
            raise problem("a Monte Carlo needs at least 2 draws (0 for none)", v)
        return v


class StudySections(Table):
    """The sections of a study file that ``kembla study`` reads beside the design and
    ``[render]``."""

    SECTIONS = True
    study: StudyTable = StudyTable()
    measure: MeasureOptionsTables = MeasureOptionsTables()


def study_sections(path, doc: dict) -> StudySections:
    """``[study]`` and ``[measure]`` of a parsed study file, validated."""
    return validate(StudySections, {k: doc[k] for k in ("study", "measure") if k in doc}, str(path))
