"""Choosing the Mitsuba variant before Dr.Jit is asked for one.

Mitsuba's fast CPU variants (``llvm_ad_*``) need libLLVM ≥ 16; with only LLVM 14/15 on
the machine Dr.Jit aborts the whole process (LLVM "Cannot select fminimum") instead of
raising. So the LLVM version is found *before* ``mitsuba`` is imported, from the library
itself and never from its file name (a ``libLLVM.so`` may be any version): each candidate
is loaded with ctypes in a child Python process, so that nothing it does can take kembla
down, and asked ``LLVMGetVersion`` (in LLVM's C API since 16; a library without it is
older, and its version is then read from the string LLVM embeds). Results are cached per
file within the process. ``DRJIT_LIBLLVM_PATH`` is then set to a suitable library, or to
a path that does not exist (which keeps the LLVM backend inactive) when there is none.

Order of preference: ``cuda_ad_mono`` when a CUDA driver is present, ``llvm_ad_mono``
with libLLVM ≥ 16 (``DRJIT_LIBLLVM_PATH`` first, if the user set it, then the usual
library folders), otherwise ``scalar_rgb`` (about 10x slower) with one line on stderr.
``KEMBLA_VARIANT`` (or ``prefer``) forces a family: "cuda", "llvm" or "scalar"; anything
else is an :class:`InputError`.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import subprocess
import sys
import tempfile

from kembla.adjust.errors import InputError

LLVM_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
             "/usr/local/lib", "/usr/lib/llvm-*/lib", "/opt/homebrew/opt/llvm/lib")
MIN_LLVM = 16
FAMILIES = ("cuda", "llvm", "scalar")
NO_LLVM = "/nonexistent/libLLVM.so"   # DRJIT_LIBLLVM_PATH that keeps Dr.Jit's LLVM backend off
_chosen: str | None = None
_probed: dict[tuple, tuple[tuple[int, int, int] | None, str]] = {}

# Run in a child process: argv[1] is the library. Prints "ok MAJOR MINOR PATCH" (LLVM >= 16,
# from LLVMGetVersion), "old MAJOR MINOR PATCH" (an LLVM without LLVMGetVersion, version from
# its embedded "LLVM version" string, 0 0 0 if none), or "no REASON".
_PROBE = r"""
import ctypes, re, sys
path = sys.argv[1]
try:
    lib = ctypes.CDLL(path)
except OSError as e:
    print("no", str(e).splitlines()[0] if str(e) else "cannot be loaded"); sys.exit()
try:
    get = lib.LLVMGetVersion
except AttributeError:
    get = None
if get is not None:
    v = [ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()]
    get.restype = None
    get(*map(ctypes.byref, v))
    print("ok", *(x.value for x in v)); sys.exit()
if not hasattr(lib, "LLVMContextCreate"):
    print("no", "not an LLVM library"); sys.exit()
m, tail = None, b""
with open(path, "rb") as f:
    while m is None and (chunk := f.read(1 << 24)):
        m, tail = re.search(rb"LLVM version (\d+)\.(\d+)\.(\d+)", tail + chunk), chunk[-64:]
print("old", *(g.decode() for g in m.groups()) if m else ("0", "0", "0"))
"""


def llvm_version(path: str) -> tuple[tuple[int, int, int] | None, str]:
    """(version, description) of the library at ``path``, read from the library itself.

    ``version`` is (major, minor, patch) only for a library that loaded and reports it; the
    description says what was found ("LLVM 14.0.6", "not an LLVM library"...). Cached per
    file (real path, size, modification time) within the process."""
    try:
        real = os.path.realpath(path)
        st = os.stat(real)
    except OSError:
        return None, "does not exist"
    key = (real, st.st_size, st.st_mtime_ns)
    if key not in _probed:
        _probed[key] = _probe(real)
    return _probed[key]


def _probe(path: str) -> tuple[tuple[int, int, int] | None, str]:
    try:
        p = subprocess.run([sys.executable, "-I", "-S", "-c", _PROBE, path], capture_output=True,
                           text=True, timeout=60, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as e:
        return None, f"could not be checked ({type(e).__name__})"
    words = p.stdout.split()
    if p.returncode != 0 or not words:
        return None, f"crashed the check (exit status {p.returncode})"
    if words[0] in ("ok", "old") and len(words) == 4 and all(w.isdigit() for w in words[1:]):
        v = tuple(int(w) for w in words[1:])
        if words[0] == "old":    # only LLVMGetVersion can make a library acceptable
            if 0 < v[0] < MIN_LLVM:
                return v, f"LLVM {'.'.join(words[1:])}"
            return None, f"LLVM without LLVMGetVersion, so older than {MIN_LLVM}"
        return v, f"LLVM {'.'.join(words[1:])}"
    return None, " ".join(words[1:]) or "unusable"


def _name_hint(path: str) -> int:
    """Major version suggested by the file name, only to try the newest first (never trusted)."""
    m = re.search(r"libLLVM(?:-(\d+)|\.so\.(\d+)|\.(\d+)\.dylib)", os.path.basename(path))
    return int(next(g for g in m.groups() if g)) if m else -1


def _candidates(dirs=None) -> list[str]:
    """Distinct libLLVM files in ``dirs`` (default LLVM_DIRS; one path per real file), likely
    newest first."""
    seen, out = set(), []
    for d in LLVM_DIRS if dirs is None else dirs:
        for path in sorted(glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(os.path.join(d, "libLLVM*.dylib"))):
            real = os.path.realpath(path)
            if real not in seen and os.path.isfile(real):
                seen.add(real)
                out.append(path)
    return sorted(out, key=_name_hint, reverse=True)


def llvm_libraries(dirs=None) -> list[tuple[int, str]]:
    """(major version, path) of every LLVM library found, newest first; the version is the
    library's own, not its file name's. Files that are not a loadable LLVM are left out."""
    found = {}
    for path in _candidates(dirs):
        version, _ = llvm_version(path)
        if version:
            found.setdefault(version[0], path)
    return sorted(found.items(), reverse=True)


def _find_llvm(paths, minimum: int = MIN_LLVM) -> tuple[str | None, list[str]]:
    """First of ``paths`` that is LLVM >= minimum, and 'path (what it is)' for each one tried."""
    tried = []
    for path in paths:
        version, what = llvm_version(path)
        if version and version[0] >= minimum:
            return path, tried
        tried.append(f"{path} ({what})")
    return None, tried


def suitable_llvm(dirs=None, minimum: int = MIN_LLVM) -> str | None:
    """Path of a libLLVM >= ``minimum`` in ``dirs`` (checked by loading it), or None."""
    return _find_llvm(_candidates(dirs), minimum)[0]


def cuda_available() -> bool:
    try:
        ctypes.CDLL("libcuda.so.1")
        return True
    except OSError:
        return False


def _family(value, source: str) -> str | None:
    if value is None or str(value).strip() == "":
        return None
    family = str(value).strip().lower()
    if family not in FAMILIES:
        raise InputError(f"{source}={value!r} is not a Mitsuba variant family: use one of {', '.join(FAMILIES)}")
    return family


def _import_mitsuba_quietly(variant: str):
    """Import mitsuba and set ``variant`` with stderr (fd 2) captured while Dr.Jit starts its
    backends, then pass on everything except Dr.Jit's notes that it did not load LLVM from
    ``NO_LLVM`` (Dr.Jit reads no setting that would silence them before it starts)."""
    if "drjit" in sys.modules:     # already started: nothing to hide
        import mitsuba as mi
        mi.set_variant(variant)
        return mi
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as cap:
        os.dup2(cap.fileno(), 2)
        try:
            import drjit as dr
            import mitsuba as mi
            dr.has_backend(dr.JitBackend.LLVM)   # waits for Dr.Jit's asynchronous start-up
            mi.set_variant(variant)
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            cap.seek(0)
            rest = [line for line in cap.read().decode(errors="replace").splitlines(keepends=True)
                    if not (NO_LLVM in line or line.startswith("jitc_llvm_init(): LLVM API initialization failed"))]
            if rest:
                sys.stderr.write("".join(rest))
                sys.stderr.flush()
    return mi


def choose_variant(prefer: str | None = None) -> str:
    """Pick and set the Mitsuba variant (once per process); returns its name.

    ``prefer``: "cuda", "llvm" or "scalar" to force a family (``KEMBLA_VARIANT`` in the
    environment does the same; ``prefer`` wins). Raises :class:`InputError` for any other
    value of either."""
    global _chosen
    if _chosen is not None:
        return _chosen
    env = _family(os.environ.get("KEMBLA_VARIANT"), "KEMBLA_VARIANT")
    prefer = _family(prefer, "[render] variant") or env
    llvm, tried = None, []
    if prefer != "scalar":
        user = os.environ.get("DRJIT_LIBLLVM_PATH", "")
        first = [user] if user and user != NO_LLVM and os.path.exists(user) else []
        seen = {os.path.realpath(p) for p in first}
        llvm, tried = _find_llvm(first + [p for p in _candidates() if os.path.realpath(p) not in seen])
    if prefer in (None, "cuda") and cuda_available():
        variant = "cuda_ad_mono"
    elif prefer in (None, "llvm", "cuda") and llvm:
        variant = "llvm_ad_mono"
    else:
        variant = "scalar_rgb"
        if prefer != "scalar":
            what = "tried " + ", ".join(tried) if tried else "no libLLVM in " + ", ".join(LLVM_DIRS)
            print(f"kembla: no libLLVM >= {MIN_LLVM} found ({what}); rendering with the slower scalar_rgb "
                  "variant (install libllvm19 for llvm_ad_mono)", file=sys.stderr, flush=True)
    # never let Dr.Jit load an older LLVM: it aborts the process on the first kernel
    os.environ["DRJIT_LIBLLVM_PATH"] = llvm if llvm else NO_LLVM
    _import_mitsuba_quietly(variant)
    _chosen = variant
    return variant
