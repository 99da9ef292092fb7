"""The schema of the measure file of ``kembla measure`` (docs/measure.md) and of the
``[measure]`` section of a study file (docs/study.md), which holds the same
``[detection]`` and ``[centre]`` tables and the identification options that do not name
a source (the study identifies from its own design)."""

from __future__ import annotations

from pydantic import Field, model_validator

from kembla.adjust.schema import (Bool, NonNegative, Positive, PositiveInt, Table, Text, choice,
                                  field_problem, number, whole)

from .background import BACKGROUNDS
from .centre import ESTIMATORS

SOURCES = {  # identification source -> the keys it needs
    "design": ("design",), "coded": ("design",), "truth": ("design", "truth"), "adjustment": ("project",)}


class ImagesTable(Table):
    file: Text = Field(None, description="table of id, path")
    folder: Text = Field(None, description="or a folder of images (the file names are the ids)")
    pattern: Text = Field(None, description="with folder: the images' names (*.png)")

    @model_validator(mode="after")
    def _file_or_folder(self):
        given = self.given()
        if not given & {"file", "folder"}:
            raise field_problem((), "give 'file' (id, path) or 'folder'")
        if {"file", "folder"} <= given:
            raise field_problem(("folder",), "give 'file' or 'folder', not both")
        if "pattern" in given and "folder" not in given:
            raise field_problem(("pattern",), "is for 'folder'")
        return self


class DetectionTable(Table):
    polarity: choice(("bright", "dark", "auto")) = Field("bright", description="bright targets on dark, dark "
                                                         "dots on white, or per image the one giving more blobs")
    block: whole(3) = Field(51, description="local-mean box of the adaptive threshold, px")
    offset: NonNegative = Field(None, description="threshold above the local mean (default 5 x the robust noise)")
    min_area: PositiveInt = Field(6, description="smallest blob, px")
    max_area: PositiveInt = Field(20000, description="largest blob, px")
    min_fill: number(0, 1, hi_open=False) = Field(0.6, description="area over the moment ellipse's area")
    min_contrast: NonNegative = Field(None, description="reject blobs whose peak is less above the local mean, DN")
    saturation: Positive = Field(None, description="reject blobs touching this value, DN")

    @model_validator(mode="after")
    def _areas(self):
        if self.min_area > self.max_area:
            raise field_problem(("max_area",), f"must not be below min_area ({self.min_area}), got {self.max_area}")
        return self


class CentreTable(Table):
    estimator: choice(ESTIMATORS, "list") = Field("centroid", description="the centring estimator")
    margin_px: whole(0, most=1000) = Field(4, description="window margin around the blob")
    background: choice(BACKGROUNDS, "list") = Field(None, description="default flat_field for dark targets, "
                                                    "median for bright ones")
    gain_dn_per_e: Positive = Field(None, description="the sensor's gain, when its data sheet is known")
    black_level_dn: NonNegative = Field(None, description="its black level")
    read_noise_dn: NonNegative = Field(None, description="its read noise")
    prnu: NonNegative = Field(None, description="its photo-response non-uniformity")
    correct_eccentricity: Bool = Field(False, description="measured centre -> projected disc centre")
    sigma_floor_px: Positive = Field(0.01, description="smallest sigma written")
    flash_shading: Positive = Field(None, description="retro targets under a flash at the camera: the sheeting's k")


class IdentificationOptions(Table):
    gate_px: Positive = Field(8.0, description="a match's distance from its prediction after the resection")
    search_px: Positive = Field(None, description="how far the first prediction may be off "
                                "(default 4 % of the diagonal)")


class IdentificationTable(IdentificationOptions):
    source: choice(SOURCES) = Field("design", description="where the approximate orientations come from")
    design: Text = Field(None, description="source design, truth, coded: a design or study file")
    truth: Text = Field(None, description="source truth: a kembla render output folder")
    project: Text = Field(None, description="source adjustment: a project file (adjusted first)")

    @model_validator(mode="after")
    def _source_files(self):
        needed = SOURCES[self.source]
        given = self.given()
        for k in needed:
            if k not in given:
                raise field_problem((), f"source '{self.source}' needs field '{k}'")
        for k in ("design", "truth", "project"):
            if k in given and k not in needed:
                raise field_problem((k,), f"not used by source '{self.source}'")
        return self


def flat_field_needs_dark_targets(detection: DetectionTable, centre: CentreTable):
    if centre.background == "flat_field" and detection.polarity == "bright":
        raise field_problem(("centre", "background"),
                            "'flat_field' is for dark targets on a lit surface (polarity 'dark')")


class MeasureOptionsTables(Table):
    """``[measure]`` of a study file: how to detect, centre and identify."""

    SECTIONS = True
    detection: DetectionTable = DetectionTable()
    centre: CentreTable = CentreTable()
    identification: IdentificationOptions = IdentificationOptions()

    @model_validator(mode="after")
    def _background(self):
        flat_field_needs_dark_targets(self.detection, self.centre)
        return self


class MeasureFile(Table):
    """A measure file: the images, and how to detect, centre and identify."""

    SECTIONS = True
    images: ImagesTable
    detection: DetectionTable = DetectionTable()
    centre: CentreTable = CentreTable()
    identification: IdentificationTable

    @model_validator(mode="after")
    def _background(self):
        flat_field_needs_dark_targets(self.detection, self.centre)
        return self
