"""The house rules that can be checked mechanically: functions short enough to read at
once, the core importing nothing from the other packages, the README's layout table
describing the tree, and code and docs that speak to a reader who has only the
repository."""

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["kembla", "adjust", "render", "measure", "experiments"]
LONGEST_FUNCTION = 120  # lines


def _sources(folders):
    return [p for f in folders for p in sorted((ROOT / f).rglob("*.py"))]


def _functions(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def test_no_function_is_longer_than_it_can_be_read():
    long = [f"{p.relative_to(ROOT)}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)"
            for p in _sources(PACKAGES) for n in _functions(p) if n.end_lineno - n.lineno + 1 > LONGEST_FUNCTION]
    assert not long, long


def test_the_core_imports_nothing_from_the_other_packages():
    pattern = re.compile(r"^\s*(from|import)\s+(kembla\.)?(render|measure|experiments)\b", re.M)
    bad = [str(p.relative_to(ROOT)) for p in _sources(["adjust"]) if pattern.search(p.read_text(encoding="utf-8"))]
    assert not bad, bad


def test_the_readme_layout_table_describes_the_tree():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = text[text.index("## Layout"):]
    layout = layout[:layout.index("\n## ", 1)]
    listed = set(re.findall(r"^\| `([^`]+)/` \|", layout, re.M))
    for path in listed:
        assert (ROOT / path).is_dir(), f"README's layout lists {path}/, which does not exist"
    tracked = subprocess.run(["git", "ls-files"], capture_output=True, text=True, cwd=ROOT).stdout.split()
    top = {t.split("/")[0] for t in tracked if "/" in t and not t.startswith(".")}
    assert top <= {p.split("/")[0] for p in listed}, f"not in README's layout: {sorted(top - listed)}"


@pytest.mark.parametrize("pattern, what", [
    (r"\b[Ii]ssues? #?[0-9]+", "an issue number"),
    (r"(?<![\w.])/(work|tmp|root|home)/\w", "a machine path"),
    (r"\.\./shared\b", "a folder outside the repository"),
])
def test_code_and_docs_name_no_tracker_and_no_machine(pattern, what):
    files = _sources(PACKAGES + ["tests", "bench"]) + sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
    here = Path(__file__).resolve()
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in files if p.resolve() != here
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if re.search(pattern, line)]
    assert not hits, f"{what} in {hits[:10]}"
