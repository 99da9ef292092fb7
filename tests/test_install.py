"""A plain (non-editable) install works on its own: a wheel built from the checkout,
installed into a fresh virtual environment and run from a folder outside the checkout,
answers ``kembla --version``, runs ``kembla demo`` to a consistent verdict, and imports
the public API. The fresh environment borrows the test environment's third-party
packages (numpy, Mitsuba, ...) through a .pth file, so nothing is downloaded; kembla
itself comes only from the wheel."""

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def source_tree(dest: Path) -> Path:
    """The checkout's files (tracked, and untracked ones git does not ignore) copied to
    ``dest``: a stale ``build/`` of the checkout cannot then slip files into the wheel
    that its package data leaves out."""
    import shutil
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, text=True)
    if listed.returncode != 0:
        return ROOT
    for name in filter(None, listed.stdout.split("\0")):
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(wheels), str(source_tree(tmp / "source"))], capture_output=True, text=True, cwd=tmp)
    assert r.returncode == 0, r.stderr
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    # third-party packages from the test environment, kembla only from the wheel
    (site / "borrowed.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    wheel = next(wheels.glob("kembla-*.whl"))
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                       capture_output=True, text=True, cwd=tmp)
    assert r.returncode == 0, r.stderr
    outside = tmp / "elsewhere"
    outside.mkdir()
    return python, outside


def run(python, cwd, *args):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([str(python), *args], capture_output=True, text=True, cwd=cwd, env=env)


def test_the_installed_package_is_the_wheel_not_the_checkout(installed):
    python, outside = installed
    r = run(python, outside, "-c", "import kembla, kembla.adjust.design, kembla.shipped as s; "
            "print(kembla.__file__); print(s.shipped_path('studies', 'cube-ring.toml').is_file())")
    assert r.returncode == 0, r.stderr
    where, shipped = r.stdout.split()
    assert not Path(where).resolve().is_relative_to(ROOT), where
    assert shipped == "True"


def test_every_study_file_of_the_checkout_is_in_the_wheel(installed):
    python, outside = installed
    files = sorted(str(f.relative_to(ROOT / "studies")) for f in (ROOT / "studies").rglob("*")
                   if f.suffix in (".toml", ".csv", ".md") and "__pycache__" not in f.parts)
    r = run(python, outside, "-c", "import sys, kembla.shipped as s; "
            "print([f for f in sys.argv[1:] if not s.shipped_path('studies', *f.split('/')).is_file()])", *files)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


def test_version_and_demo_from_outside_the_checkout(installed):
    python, outside = installed
    r = run(python, outside, "-m", "kembla.experiments.cli", "--version")
    assert r.returncode == 0 and r.stdout.startswith("kembla "), (r.stdout, r.stderr)
    r = run(python, outside, "-m", "kembla.experiments.cli", "demo", "--out", "demo", "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads((outside / "demo" / "summary.json").read_text())
    assert s["verdict"].startswith("predicted precision is consistent"), s["verdict"]


def test_the_api_examples_run_against_the_installed_package(installed):
    python, outside = installed
    import re
    page = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", page, flags=re.S | re.M)
    script = outside / "api_examples.py"
    script.write_text("\n".join(b for b in blocks if not b.startswith("# rendered")), encoding="utf-8")
    r = run(python, outside, str(script))
    assert r.returncode == 0, r.stderr
