"""The guard that picks Mitsuba's variant (render/variant.py): the LLVM version is read from
the library, never from its file name (a ``libLLVM.so`` pointing to LLVM 14/15 is refused;
with 15 Dr.Jit would abort the process), a bogus ``KEMBLA_VARIANT`` is an InputError, and
the scalar fallback says so in one plain line. Every choice runs in a child process, so an
abort shows as a failed test rather than a crashed run."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIB = Path("/usr/lib/x86_64-linux-gnu")
LLVM = {v: LIB / f"libLLVM-{v}.so" for v in (14, 15, 19)}


def need(*versions):
    missing = [str(LLVM[v]) for v in versions if not LLVM[v].exists()]
    if missing:
        pytest.skip(f"needs {', '.join(missing)}")


def linked(tmp_path, version, name="libLLVM.so"):
    d = tmp_path / f"llvm{version}"
    d.mkdir()
    (d / name).symlink_to(LLVM[version])
    return d / name


# In the child: restrict the library search to DIRS, choose, then (for an LLVM variant)
# run a kernel that uses fminimum, the instruction LLVM 14/15 cannot select.
CHOOSE = """
import os, sys
import kembla.render.variant as v
v.LLVM_DIRS = tuple(sys.argv[1:])
variant = v.choose_variant()
print("VARIANT", variant)
print("LLVMPATH", os.environ["DRJIT_LIBLLVM_PATH"])
if variant.startswith("llvm"):
    import mitsuba as mi, drjit as dr
    x = dr.minimum(mi.Float([1.0, 2.0, 3.0]) * mi.Float(0.5), mi.Float(1.2))
    print("KERNEL", list(x))
"""


def choose(dirs, **env):
    pytest.importorskip("mitsuba")
    e = {k: val for k, val in os.environ.items() if k not in ("KEMBLA_VARIANT", "DRJIT_LIBLLVM_PATH")}
    e.update({"KEMBLA_VARIANT": "llvm", **{k: str(val) for k, val in env.items()}})
    p = subprocess.run([sys.executable, "-c", CHOOSE, *map(str, dirs)], capture_output=True, text=True,
                       cwd=ROOT, env=e, timeout=300)
    assert p.returncode == 0, f"exit status {p.returncode}\n{p.stdout}\n{p.stderr}"
    out = dict(line.split(" ", 1) for line in p.stdout.splitlines() if " " in line)
    return out, p.stderr


@pytest.mark.parametrize("version", [14, 15])
def test_unversioned_old_llvm_is_refused(tmp_path, version):
    """A symlink libLLVM.so -> LLVM 14/15, both as DRJIT_LIBLLVM_PATH and as the only library
    in the search: refused without a crash, scalar fallback with one line naming it."""
    need(version)
    link = linked(tmp_path, version)
    out, err = choose([link.parent], DRJIT_LIBLLVM_PATH=link)
    assert out["VARIANT"] == "scalar_rgb"
    assert out["LLVMPATH"] != str(link) and not os.path.exists(out["LLVMPATH"])
    lines = err.splitlines()
    assert len(lines) == 1, err                       # one line, nothing from Dr.Jit, no warning
    assert lines[0].startswith("kembla: no libLLVM >= 16 found") and "scalar_rgb" in lines[0]
    assert str(link) in lines[0] and f"LLVM {version}." in lines[0]
    assert "Warning" not in err and "jit_" not in err


@pytest.mark.parametrize("version", [14, 15])
def test_unversioned_old_llvm_path_falls_back_to_a_good_one(tmp_path, version):
    """DRJIT_LIBLLVM_PATH pointing to an unversioned LLVM 14/15: the guard ignores it and uses
    the LLVM 19 it finds instead; the fminimum kernel runs."""
    need(version, 19)
    link = linked(tmp_path, version)
    good = linked(tmp_path, 19, "libLLVM-19.so")
    out, err = choose([good.parent], DRJIT_LIBLLVM_PATH=link)
    assert out["VARIANT"] == "llvm_ad_mono"
    assert out["LLVMPATH"] == str(good)
    assert out["KERNEL"] == "[0.5, 1.0, 1.2000000476837158]"


def test_unversioned_llvm19_is_accepted(tmp_path):
    need(19)
    link = linked(tmp_path, 19)
    from kembla.render.variant import llvm_version, suitable_llvm
    assert llvm_version(str(link))[0][0] == 19
    assert suitable_llvm([str(link.parent)]) == str(link)
    out, err = choose([tmp_path / "empty"], DRJIT_LIBLLVM_PATH=link)
    assert out["VARIANT"] == "llvm_ad_mono" and out["LLVMPATH"] == str(link)
    assert out["KERNEL"] == "[0.5, 1.0, 1.2000000476837158]"
    assert err == ""


def test_file_names_are_not_trusted(tmp_path):
    """A file named like LLVM 19 that is not a library, and LLVM 14 named as 19: refused."""
    from kembla.render.variant import llvm_libraries, llvm_version, suitable_llvm
    (tmp_path / "libLLVM.so.19.1").write_bytes(b"")
    (tmp_path / "libLLVM-19.so").write_bytes(b"\x7fELF not really")
    assert suitable_llvm([str(tmp_path)]) is None
    assert llvm_libraries([str(tmp_path)]) == []
    assert llvm_version(str(tmp_path / "missing.so")) == (None, "does not exist")
    if LLVM[14].exists():
        fake = tmp_path / "fake"
        fake.mkdir()
        (fake / "libLLVM-19.so").symlink_to(LLVM[14])
        assert suitable_llvm([str(fake)]) is None
        assert llvm_libraries([str(fake)]) == [(14, str(fake / "libLLVM-19.so"))]


def test_version_is_cached_per_path(tmp_path, monkeypatch):
    need(15)
    import kembla.render.variant as v
    link = linked(tmp_path, 15)
    v._probed.clear()
    calls = []
    run = subprocess.run
    monkeypatch.setattr(v.subprocess, "run", lambda *a, **k: calls.append(a) or run(*a, **k))
    first = v.llvm_version(str(link))
    assert first[0][0] == 15 and first[1].startswith("LLVM 15.")
    assert v.llvm_version(str(link)) == first and v.llvm_version(str(LLVM[15])) == first
    assert len(calls) == 1


def test_bogus_kembla_variant_is_an_input_error(monkeypatch):
    import kembla.render.variant as v
    from kembla.adjust.errors import InputError
    monkeypatch.setattr(v, "_chosen", None)
    monkeypatch.setenv("KEMBLA_VARIANT", "bogus")
    with pytest.raises(InputError) as e:
        v.choose_variant()
    msg = str(e.value)
    assert "\n" not in msg and "KEMBLA_VARIANT" in msg and "bogus" in msg
    assert all(f in msg for f in ("cuda", "llvm", "scalar"))
    monkeypatch.delenv("KEMBLA_VARIANT")
    with pytest.raises(InputError, match="bogus"):
        v.choose_variant("bogus")


def test_bogus_kembla_variant_from_the_command_line(tmp_path):
    """Same in a fresh process: the error names the variable, nothing renders."""
    code = "from kembla.render.variant import choose_variant; print(choose_variant())"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "KEMBLA_VARIANT": "bogus"}, timeout=120)
    assert p.returncode == 1 and p.stdout == ""
    assert "InputError: KEMBLA_VARIANT='bogus'" in p.stderr and "no libLLVM" not in p.stderr
