"""Choosing the Mitsuba variant before Dr.Jit is asked for one.

Mitsuba's fast CPU variants (``llvm_ad_*``) need libLLVM ≥ 16; with only LLVM 14/15 on
the machine Dr.Jit aborts the whole process (LLVM "Cannot select fminimum") instead of
raising. So the LLVM version is found from the library files *before* ``mitsuba`` is
imported: ``DRJIT_LIBLLVM_PATH`` is set to a suitable library, or to a path that does
not exist (which keeps the LLVM backend inactive) when there is none. Order of
preference: ``cuda_ad_mono`` when a CUDA driver is present, ``llvm_ad_mono`` with
libLLVM ≥ 16, otherwise ``scalar_rgb`` (about 10x slower) with a warning.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import warnings

LLVM_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
             "/usr/local/lib", "/usr/lib/llvm-*/lib", "/opt/homebrew/opt/llvm/lib")
_chosen: str | None = None


def llvm_libraries(dirs=LLVM_DIRS) -> list[tuple[int, str]]:
    """(major version, path) of every libLLVM shared library found, newest first."""
    found = {}
    for d in dirs:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(os.path.join(d, "libLLVM*.dylib")):
            name = os.path.basename(path)
            m = re.match(r"libLLVM[-.]?(\d+)", name) or re.match(r"libLLVM\.so\.(\d+)", name)
            if m:
                found.setdefault(int(m.group(1)), path)
    return sorted(found.items(), reverse=True)


def suitable_llvm(dirs=LLVM_DIRS, minimum: int = 16) -> str | None:
    for version, path in llvm_libraries(dirs):
        if version >= minimum:
            return path
    return None


def cuda_available() -> bool:
    try:
        ctypes.CDLL("libcuda.so.1")
        return True
    except OSError:
        return False


def choose_variant(prefer: str | None = None) -> str:
    """Pick and set the Mitsuba variant (once per process); returns its name.

    ``prefer``: "cuda", "llvm" or "scalar" to force a family (``KEMBLA_VARIANT`` in the
    environment does the same)."""
    global _chosen
    if _chosen is not None:
        return _chosen
    prefer = prefer or os.environ.get("KEMBLA_VARIANT")
    llvm = os.environ.get("DRJIT_LIBLLVM_PATH") if os.path.exists(os.environ.get("DRJIT_LIBLLVM_PATH", "")) else None
    if llvm is not None:
        m = re.search(r"LLVM[-.]?(?:so\.)?(\d+)", os.path.basename(llvm))
        if m and int(m.group(1)) < 16:
            llvm = None
    llvm = llvm or suitable_llvm()
    if prefer in (None, "cuda") and cuda_available():
        variant = "cuda_ad_mono"
    elif prefer in (None, "llvm", "cuda") and llvm:
        variant = "llvm_ad_mono"
    else:
        variant = "scalar_rgb"
        if prefer != "scalar":
            warnings.warn("no libLLVM >= 16 found (install the Debian package libllvm19): rendering with "
                          "Mitsuba's scalar_rgb variant, about 10x slower", RuntimeWarning, stacklevel=2)
    # never let Dr.Jit load an older LLVM: it aborts the process on the first kernel
    os.environ["DRJIT_LIBLLVM_PATH"] = llvm if variant == "llvm_ad_mono" else "/nonexistent/libLLVM.so"
    import mitsuba as mi
    mi.set_variant(variant)
    _chosen = variant
    return variant
