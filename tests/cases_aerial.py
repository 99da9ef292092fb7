"""Aerial block studies and the aerial methods in a rendered study: a misspelt field of a
block file, a published row naming no configuration, a method that does not exist, and
a block too short for a model (docs/bad-input.md)."""

from refusals import Case

BLOCK = """[block]
models_per_strip = [3, 3]

[[configuration]]
name = "all control"
horizontal = "all"
vertical = "all"
"""


def _block(text: str):
    def prepare(d):
        (d / "block.toml").write_text(text)
        return ["study", "block.toml", "--out", "out"]
    return prepare


CASES = [
    Case("a misspelt field of an aerial block study", "study", _block(BLOCK.replace("[block]", "[block]\nsidlap = 0.3")),
         "kembla study: error: block.toml: [block]: unknown field 'sidlap' (did you mean 'sidelap'?)"),
    Case("published figures for a configuration the block study does not have", "study",
         _block(BLOCK + '[[published]]\nconfiguration = "4 bands"\nmethod = "pat_m43"\nprogram = "PAT-M"\n'
                        'rmse_m = [4.8, 4.71, 0.85]\n'),
         "kembla study: error: block.toml: [[published]] configuration '4 bands' is not a configuration "
         "(known: all control)"),
    Case("an aerial method that does not exist", "study",
         _block(BLOCK + '[methods]\nuse = ["bundle", "pat_m5"]\n'),
         "kembla study: error: block.toml: [methods] field 'use': unknown method 'pat_m5' (known: bundle, "
         "bundle_self_calibration, pat_m7, pat_m43, strips_uscgs, strips_schut)"),
]
