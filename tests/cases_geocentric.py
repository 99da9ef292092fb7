"""The refusals of [control] crs and rounding_m (docs/geocentric-frame.md): the cases of
docs/bad-input.md for the geocentric object frame."""

from refusals import Case, copy_example, edit

ADJUST = ["adjust", "project.toml", "--out", "out"]


def _control(*lines, units=None, row=None):
    """A prepare: the DBAT example with ``lines`` in its [control] table (fixed = true
    taken out), [project] units, or the first control row replaced by ``row``."""
    def prepare(d):
        copy_example(d)
        edit(d / "project.toml", "fixed = true", "\n".join(lines))
        if units is not None:
            edit(d / "project.toml", "[[camera]]", f'[project]\nunits = "{units}"\n\n[[camera]]')
        if row is not None:
            edit(d / "control-fixed.txt", "1001,CP1,0,1,0", row)
        return ADJUST
    return prepare


CASES = [
    Case("a `[control] crs` that PROJ does not know", "adjust", _control('crs = "EPSG:99999"'),
         "kembla adjust: error: project.toml: [control] field 'crs': 'EPSG:99999': not a coordinate reference system PROJ knows (give 'geodetic' or e.g. 'EPSG:32617')"),
    Case("a geocentric `[control] crs` (the object frame is geocentric already)", "adjust",
         _control('crs = "EPSG:4978"'),
         "kembla adjust: error: project.toml: [control] field 'crs': 'EPSG:4978' is a Geocentric CRS: give 'geodetic', a geographic or a projected CRS (heights are ellipsoidal)"),
    Case("a compound `[control] crs` with heights above a geoid", "adjust", _control('crs = "EPSG:32617+5703"'),
         "kembla adjust: error: project.toml: [control] field 'crs': 'EPSG:32617+5703' is a Compound CRS: give 'geodetic', a geographic or a projected CRS (heights are ellipsoidal)"),
    Case("a `[control] crs` in US survey feet", "adjust", _control('crs = "EPSG:2227"'),
         "kembla adjust: error: project.toml: [control] field 'crs': 'EPSG:2227': coordinates in US survey foot, not metres"),
    Case("a `[control] crs` that is a number", "adjust", _control("crs = 32617"),
         "kembla adjust: error: project.toml: [control] field 'crs': must be 'geodetic' or a CRS PROJ knows, in quotes (e.g. 'EPSG:32617'), got 32617"),
    Case("`[control] crs` with `[project] units` other than metres", "adjust",
         _control('crs = "geodetic"', "fixed = true", units="mm"),
         'kembla adjust: error: project.toml: [control] field \'crs\': the geocentric frame is in metres: [project] units must be "m", not "mm"'),
    Case("a latitude beyond 90° with `[control] crs = \"geodetic\"`", "adjust",
         _control('crs = "geodetic"', "fixed = true", row="1001,CP1,95,1,0"),
         "kembla adjust: error: control-fixed.txt:4: field 'X': latitude 95° lies outside [-90°, 90°] (with crs 'geodetic', X is the latitude)"),
    Case("`[control] rounding_m = 0`", "adjust", _control("rounding_m = 0"),
         "kembla adjust: error: project.toml: [control] field 'rounding_m': must be a positive number of metres or a list of three (one per coordinate, 0: not rounded), got 0"),
    Case("`[control] rounding_m` with two steps", "adjust", _control("rounding_m = [100, 100]"),
         "kembla adjust: error: project.toml: [control] field 'rounding_m': must be a positive number of metres or a list of three (one per coordinate, 0: not rounded), got [100, 100]"),
    Case("`[control] rounding_m` with held control (fixed = true)", "adjust",
         _control("fixed = true", "rounding_m = 100"),
         "kembla adjust: error: project.toml: [control] field 'rounding_m': held control (fixed = true) takes no rounding: rounded coordinates are weighted by step²/12"),
    Case("a longitude-first geographic `[control] crs` (the columns are read latitude first)", "adjust",
         _control('crs = "OGC:CRS84"'), "kembla adjust: error: project.toml: [control] field 'crs': 'OGC:CRS84' gives longitude first; the columns of a geographic CRS are read latitude first: give 'geodetic' or a latitude-first CRS such as 'EPSG:4326'"),
]
