"""The schema of an aerial block study file (docs/aerial.md): a simulated block of
strips, its camera, its control, the control configurations to adjust it under, the
methods, and the published figures to print beside kembla's."""

from __future__ import annotations

from pydantic import Field

from kembla.adjust.schema import (Bool, Count, NonNegative, Positive, Table, Text, choice, names_from, number, problem,
                                  validate, value_type, whole)

from .triangulation import METHODS

FRASER_TERMS = ("xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2")
EBNER_TERMS = tuple(f"b{k}" for k in range(1, 13))


def _models(v):
    if not (isinstance(v, list) and v and all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 200
                                              for x in v)):
        raise problem("must be a list of whole numbers from 1 to 200, one per strip", v)
    return v


def three_metres(v):
    """[X, Y, Z]: three numbers >= 0 (metres)."""
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        and x >= 0 for x in v)):
        raise problem("must be [X, Y, Z], three numbers >= 0", v)
    return [float(x) for x in v]


def _systematic(v):
    if not isinstance(v, dict):
        raise problem("must be a table of Fraser parameters", v)
    for k, x in v.items():
        if k not in FRASER_TERMS:
            raise problem(f"has '{k}', not one of {', '.join(FRASER_TERMS)}", v)
        if not isinstance(x, (int, float)) or isinstance(x, bool):
            raise problem(f"'{k}' must be a number", v)
    return {k: float(x) for k, x in v.items()}


class BlockTable(Table):
    name: Text = Field("block", description="the study's name")
    seed: Count = Field(1, description="every random draw comes from it")
    models_per_strip: value_type(list, _models, "list of whole numbers, one per strip") = Field(
        [4, 4], description="models in each strip (photographs: one more)")
    photo_scale: number(100, 1e7) = Field(10000.0, description="the photo scale number (1 : scale)")
    overlap: number(0.5, 0.9) = Field(0.6, description="forward overlap")
    sidelap: number(0.05, 0.6) = Field(0.25, description="side overlap")
    ground_height_m: number(-500, 8000, lo_open=False) = Field(0.0, description="mean ground height above sea level, m")
    relief_m: NonNegative = Field(0.0, description="peak-to-peak relief of the terrain, m")
    relief_wavelength_m: Positive = Field(5000.0, description="wavelength of the terrain's waves, m")
    position_sigma_m: NonNegative = Field(30.0, description="scatter of the projection centres about the plan, m")
    tilt_sigma_deg: number(0, 10, lo_open=False) = Field(0.5, description="scatter of the tilts, degrees")
    kappa_sigma_deg: number(0, 30, lo_open=False) = Field(1.0, description="scatter of kappa, degrees")
    alternate_direction: Bool = Field(True, description="every other strip flown the other way")
    earth_curvature: Bool = Field(True, description="the photographs are of a curved earth (map frame with heights)")
    refraction: Bool = Field(True, description="the rays are bent by the standard atmosphere")
    draws: Count = Field(0, description="further photographings of the block (image noise and control errors "
                         "drawn anew), for the RMSE over draws; --draws overrides")


class CameraTable(Table):
    c_mm: Positive = Field(152.0, description="principal distance, mm")
    format_mm: Positive = Field(230.0, description="side of the square format, mm")
    sigma_um: Positive = Field(4.0, description="image noise per coordinate, micrometres")
    systematic: value_type(dict, _systematic, "table of Fraser parameters") = Field(
        {}, description="the true camera's errors the calibration does not have (Fraser terms, mm-based)")


class ControlTable(Table):
    horizontal: whole(4, most=10000) = Field(4, description="horizontal control points (the four corners first)")
    vertical: whole(3, most=100000) = Field(10, description="vertical control points")
    sigma_horizontal_m: Positive = Field(0.1, description="their sigma (errors drawn with it), m")
    sigma_vertical_m: Positive = Field(0.1, description="their sigma, m")
    gnss_sigma_m: NonNegative = Field(0.0, description="projection centres observed (GNSS) with this sigma, "
                                      "errors drawn (0: not observed), m")
    attitude_sigma_deg: NonNegative = Field(0.0, description="attitudes observed (INS) with this sigma about each "
                                            "axis, errors drawn (0: not observed; the bundle only), degrees")


class ConfigurationTable(Table):
    name: Text = Field(description="as the report prints it")
    horizontal: choice(("all", "corners")) = Field("corners", description="horizontal control used")
    vertical: choice(("all", "bands")) = Field("bands", description="vertical control used")
    bands: whole(2, most=100) = Field(2, description="cross-chains of vertical control, evenly spaced, the "
                                      "block's ends included (2: the ends of the lines)")
    band_width: number(0, 10) = Field(0.6, description="half-width of a band, in bases")


class MethodsTable(Table):
    use: names_from(METHODS, "method") = Field(list(METHODS), description="the methods to run")
    self_calibration_model: choice(("fraser", "ebner")) = Field(
        "fraser", description="the additional parameters of bundle_self_calibration: Fraser's terms, or Ebner's "
        "twelve on a grid of the image base")
    self_calibration: names_from(FRASER_TERMS + EBNER_TERMS, "parameter") = Field(
        ["K1", "K2", "P1", "P2", "B1", "B2"], description="free in bundle_self_calibration (Fraser's names, or "
        "b1 ... b12 with the ebner model)")
    refine: Bool = Field(True, description="correct refraction and earth curvature (docs/image-refinement.md)")
    planimetric_degree: whole(1, 4) = Field(2, description="Schut's planimetric polynomial")
    height_degree: whole(1, 4) = Field(2, description="Schut's height polynomial")


class PublishedRow(Table):
    configuration: Text = Field(description="a configuration's name")
    method: choice(METHODS) = Field(description="kembla's method the published one corresponds to")
    program: Text = Field(description="the published program's name")
    rmse_m: value_type(list, three_metres, "[X, Y, Z] in m") = Field(description="published RMSE X, Y, Z, m")
    points: choice(("check", "control")) = Field("check", description="check points, or residuals at control")


class BlockFile(Table):
    SECTIONS = True
    block: BlockTable = BlockTable()
    camera: CameraTable = CameraTable()
    control: ControlTable = ControlTable()
    configuration: list[ConfigurationTable] = Field(min_length=1)
    methods: MethodsTable = MethodsTable()
    published: list[PublishedRow] = []
    source: Text = Field("", description="where the published figures come from")


def load_block_file(path) -> BlockFile:
    from kembla.adjust.toml_fields import load_toml
    doc = load_toml(path)
    out = validate(BlockFile, doc, str(path))
    b, c = out.block, out.camera
    height = b.ground_height_m + b.photo_scale * c.c_mm / 1000.0
    if b.refraction and height > 20000.0:
        from kembla.adjust.errors import InputError
        raise InputError(f"{path}: [block] field 'photo_scale': 1:{b.photo_scale:g} with c = {c.c_mm:g} mm flies "
                         f"{height:.0f} m above sea level; the standard atmosphere of the refraction ends at 20 km "
                         "(refraction = false to leave it out)")
    m = out.methods
    own = FRASER_TERMS if m.self_calibration_model == "fraser" else EBNER_TERMS
    stray = [n for n in m.self_calibration if n not in own]
    if stray:
        from kembla.adjust.errors import InputError
        raise InputError(f"{path}: [methods] field 'self_calibration': '{stray[0]}' is not a parameter of the "
                         f"{m.self_calibration_model} model ({', '.join(own)})")
    names = [c.name for c in out.configuration]
    for row in out.published:
        if row.configuration not in names:
            from kembla.adjust.errors import InputError
            raise InputError(f"{path}: [[published]] configuration '{row.configuration}' is not a configuration "
                             f"(known: {', '.join(names)})")
    return out


def is_block_file(doc: dict) -> bool:
    """A study file of this kind has a ``[block]`` table."""
    return "block" in doc

