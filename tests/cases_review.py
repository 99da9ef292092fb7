"""Values a review found accepted: overlapping grid targets, a one-draw Monte Carlo and a
station that looks at itself gave a precision, NaN statistics or a traceback; the cases
of docs/bad-input.md that refuse them."""

from refusals import Case, append, copy_study, edit

SELF_AIMED = "\n[[station]]\nposition = [0, -3.2, 0.5]\nlook_at = [0, -3.2, 0.5]\n"


def _study(command, change, study="cube-ring.toml"):
    """A prepare: a shipped study changed by ``change(path)``, given to ``command``."""
    def prepare(d):
        change(copy_study(d, study))
        return [command, "s.toml", "--out", "out"]
    return prepare


def _edit(old, new):
    return lambda path: edit(path, old, new)


def _append(text):
    return lambda path: append(path, text)


CASES = [
    Case("a grid `spacing` smaller than the target `diameter` (overlapping targets given a precision)", "design",
         _study("design", _edit("spacing = 0.15", "spacing = 0.01")),
         "kembla design: error: s.toml: [targets] field 'spacing': must be at least 'diameter' (0.012) "
         "or the targets overlap, got 0.01"),
    Case("`[study] draws = 1` (NaN variance, 100 % false alarms)", "study",
         _study("study", _edit("[study]\n", "[study]\ndraws = 1\n")),
         "kembla study: error: s.toml: [study] field 'draws': a Monte Carlo needs at least 2 draws (0 for none), "
         "got 1"),
    Case("a `[[station]]` whose `look_at` is its `position` (a misleading error)", "design",
         _study("design", _append(SELF_AIMED), "cube-render.toml"),
         "kembla design: error: s.toml: [[station]] #1 field 'look_at': equals 'position': a camera needs a "
         "direction to look along"),
    Case("a `[[station]]` whose `look_at` is its `position` (a LinAlgError traceback)", "render",
         _study("render", _append(SELF_AIMED), "cube-render.toml"),
         "kembla render: error: s.toml: [[station]] #1 field 'look_at': equals 'position': a camera needs a "
         "direction to look along"),
    Case("a `[[ring]]` `distance` too small to move its stations off their centre (a misleading error)",
         "design", _study("design", _edit("distance = 3.2", "distance = 1e-20\ncentre = [0, -5, 0.5]"),
                          "cube-render.toml"),
         "kembla design: error: s.toml: [[ring]] #1 field 'distance': too small to set the stations apart from "
         "the centre they look at, got 1e-20"),
]
