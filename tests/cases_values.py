"""Values that were once accepted without a word, and gave a silently wrong result or a
traceback: the cases of docs/bad-input.md that name one value of a design, render or
study file."""

from refusals import Case, copy_study, edit


def _study_edit(command, old, new, *extra, study="cube-render.toml"):
    """A prepare: a shipped study with one edit, given to ``command``."""
    def prepare(d):
        copy_study(d, study)
        edit(d / "s.toml", old, new)
        return [command, "s.toml", "--out", "out", *extra]
    return prepare


CASES = [
    Case("`full_well_e = nan` (all-black images, exit 0)", "render",
         _study_edit("render", "full_well_e = 30000", "full_well_e = nan"), "kembla render: error: s.toml: [render.sensor] field 'full_well_e': must be a finite number, got nan"),
    Case("`gain_dn_per_e = 1e30` (a failing study overwrote the earlier run's images)", "study",
         _study_edit("study", "gain_dn_per_e = 2.0", "gain_dn_per_e = 1e30"), 'kembla study: error: s.toml: no target was identified in any image', slow=True),
    Case("a zero `facing` vector (dropped a face's targets without a word)", "design",
         _study_edit("design", "facing = [[1, 0, 0]", "facing = [[0, 0, 0]"), "kembla design: error: s.toml: [targets] field 'facing': must be a list of directions [x, y, z], not all zero, got [[0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]"),
    Case("`seed = \"one\"` (a traceback)", "design", _study_edit("design", "seed = 1", 'seed = "one"'), "kembla design: error: s.toml: [design] field 'seed': must be a whole number >= 0, got 'one'"),
    Case("`seed = \"one\"` in [render] (a traceback)", "render",
         _study_edit("render", "crop = true\nseed = 1", 'crop = true\nseed = "one"'), "kembla render: error: s.toml: [render] field 'seed': must be a whole number >= 0, got 'one'"),
    Case("a negative object size", "design",
         _study_edit("design", "extents = [1.0", "extents = [-1.0"), "kembla design: error: s.toml: [object] field 'extents': must be a list of 3 positive numbers, got [-1.0, 1.0, 1.0]"),
]
