"""The examples of docs/api.md run: every ```python block, in order, as one script;
the block that renders a study (its first line ``# rendered``) as a test of its own,
which needs Mitsuba's fast variant (``-k "not rendered"`` leaves it out)."""

import re
from pathlib import Path

import pytest

API_PAGE = Path(__file__).resolve().parents[1] / "docs" / "api.md"
RENDERED = "# rendered"


def examples() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", API_PAGE.read_text(), flags=re.S | re.M)


def test_the_page_has_examples_of_every_task():
    code = "\n".join(examples())
    for name in ("api.Network(", "api.run_adjustment(", "DatumSpec(\"free\")", "DatumSpec(\"control\")",
                 "self_calibrating", ".covariance", "covariance_a_priori", ".precision", ".reliability",
                 "mdb_mm", "api.analyse_design(", "api.run_study("):
        assert name in code, name


def test_the_api_examples_run():
    namespace = {"__name__": "docs_api"}
    for k, block in enumerate(examples()):  # a loop over the page's examples, in order
        if not block.startswith(RENDERED):
            exec(compile(block, f"{API_PAGE.name} example {k + 1}", "exec"), namespace)


def test_the_rendered_study_example_runs():
    pytest.importorskip("mitsuba")
    from kembla.render.variant import choose_variant
    if choose_variant().startswith("scalar"):
        pytest.skip("Mitsuba's scalar variant only: too slow for this test")
    blocks = [b for b in examples() if b.startswith(RENDERED)]
    assert blocks
    for k, block in enumerate(blocks):
        exec(compile(block, f"{API_PAGE.name} rendered example {k + 1}", "exec"), {"__name__": "docs_api"})


def test_the_public_names_are_documented_and_nothing_private_is_exported():
    from kembla import api
    page = API_PAGE.read_text()
    for name in api.__all__:
        assert not name.startswith("_") and hasattr(api, name), name
        assert f"`{name}`" in page or f"`{name}," in page or f", `{name}`" in page, name
