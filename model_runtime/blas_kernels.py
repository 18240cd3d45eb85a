# SPDX-License-Identifier: GPL-3.0-or-later
"""Let numpy's OpenBLAS use the vector kernels this CPU has when it fell back to its oldest.

OpenBLAS picks its kernels when it loads, from the CPU's model number. Releases before 0.3.25
do not know some newer Intel models (Emerald Rapids, model 207, among them) and fall back to
their "Prescott" SSE3 kernels (OpenBLAS issue 4267, fixed by pull request 4268). numpy 1.26's
wheels (bpy 5.0.1 from pip runs on them) carry OpenBLAS 0.3.23, so on such a machine every
float32 product runs at a fifth of the speed the CPU allows: the numpy engine is mostly small
products. A numpy without OpenBLAS, or with one that chose well, is left as it is.

`use_cpu_kernels()` re-runs OpenBLAS's own selection (its exported gotoblas_dynamic_quit and
gotoblas_dynamic_init, the code it runs at load time) with OPENBLAS_CORETYPE naming the
kernels the CPU's flags allow, then checks products against numpy's own loops and goes back
to Prescott if anything is off. It does nothing unless all of these hold: Linux (the flags
come from /proc/cpuinfo), an OpenBLAS built with runtime selection, its core is "Prescott",
the user has not set OPENBLAS_CORETYPE, S2AG_KEEP_BLAS_CORE is unset (or "0"), the CPU has
AVX2 and FMA (Haswell kernels) or AVX-512 (SkylakeX kernels), and no other Python thread is
running: while OpenBLAS re-selects, a BLAS call in another thread would find no kernels and
crash. The add-on calls it from register() and again before each Animate (both on the main
thread, with no worker of its own running); when other threads are running (an add-on's
worker, say), it says so and tries again at the next call.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys
import threading

import numpy as np

FALLBACK = "Prescott"
SKYLAKEX_FLAGS = {"avx512f", "avx512dq", "avx512cd", "avx512bw", "avx512vl"}
HASWELL_FLAGS = {"avx2", "fma"}
OPT_OUT = "S2AG_KEEP_BLAS_CORE"

_done: str | None = None   # what the switch did: it runs once per process
_last = ""                 # the last call's line, for status displays
_lock = threading.Lock()


def core_for_flags(flags) -> str | None:
    """The best OpenBLAS kernels for a CPU with these /proc/cpuinfo flags (None: none better
    than the fallback)."""
    flags = set(flags)
    if SKYLAKEX_FLAGS <= flags:
        return "SkylakeX"
    if HASWELL_FLAGS <= flags:
        return "Haswell"
    return None


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> set:
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as f:
            text = f.read()
    except OSError:
        return set()
    m = re.search(r"^flags\s*:(.*)$", text, re.MULTILINE)
    return set(m.group(1).split()) if m else set()


class OpenBLAS:
    """The OpenBLAS that numpy loaded, through the few symbols this module needs."""

    def __init__(self, path: str):
        self.path = path
        self.lib = ctypes.CDLL(path)   # already loaded by numpy: the same instance
        names = ("openblas_get_corename64_", "scipy_openblas_get_corename64_",
                 "openblas_get_corename")
        corename = next((getattr(self.lib, n) for n in names if hasattr(self.lib, n)), None)
        if corename is None:
            raise OSError(f"{path} has no openblas_get_corename")
        corename.restype = ctypes.c_char_p
        self._corename = corename
        self.can_reselect = all(hasattr(self.lib, n) for n in
                                ("gotoblas_dynamic_quit", "gotoblas_dynamic_init"))

    def core(self) -> str:
        return self._corename().decode("ascii", "replace")

    def select(self, core: str) -> str:
        """Re-run OpenBLAS's runtime selection with OPENBLAS_CORETYPE=core; the core now."""
        before = os.environ.get("OPENBLAS_CORETYPE")
        os.environ["OPENBLAS_CORETYPE"] = core
        try:
            self.lib.gotoblas_dynamic_quit()
            self.lib.gotoblas_dynamic_init()
        finally:
            if before is None:
                del os.environ["OPENBLAS_CORETYPE"]
            else:
                os.environ["OPENBLAS_CORETYPE"] = before
        return self.core()


def loaded_openblas(maps: str = "/proc/self/maps") -> OpenBLAS | None:
    """The OpenBLAS library mapped into this process (Linux), numpy's first, or None."""
    try:
        with open(maps, encoding="utf-8", errors="replace") as f:
            # address perms offset dev inode path: the path is the rest (it may hold spaces)
            mapped = {fields[5] for fields in (line.rstrip("\n").split(maxsplit=5) for line in f)
                      if len(fields) == 6}
    except OSError:
        return None
    found = [p for p in mapped if re.search(r"openblas[^/]*\.so[^/]*$", p)]
    paths = sorted(found, key=lambda p: ("numpy" not in p, p))
    for path in paths:
        try:
            return OpenBLAS(path)
        except OSError:
            continue
    return None


def current_core() -> str | None:
    """The kernels numpy's OpenBLAS runs now ("SkylakeX", "Prescott", ...); None without one."""
    blas = loaded_openblas()
    return blas.core() if blas else None


def products_agree() -> bool:
    """float32 and float64 products through BLAS (matrix-matrix and matrix-vector) against
    the same products by numpy's own loops (einsum), in float64."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((67, 131)), rng.standard_normal((131, 45))
    exact = np.einsum("ij,jk->ik", a, b)
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    exact32 = np.einsum("ij,jk->ik", a32.astype(np.float64), b32.astype(np.float64))
    return bool(np.allclose(a32 @ b32, exact32, rtol=1e-4, atol=1e-4)
                and np.allclose(a32[:1] @ b32, exact32[:1], rtol=1e-4, atol=1e-4)
                and np.allclose(a @ b, exact, rtol=1e-12, atol=1e-12)
                and np.allclose(a[:1] @ b, exact[:1], rtol=1e-12, atol=1e-12))


def use_cpu_kernels() -> str:
    """Switch OpenBLAS from its fallback kernels to the CPU's (see the module docstring).

    Returns what happened, in one line ("" when there was nothing to do). The switch runs
    once per process; later calls return its line. Skipped while other Python threads run
    (the line says so), and tried again at the next call.
    """
    global _done, _last
    with _lock:
        if _done is None:
            blas, wanted = _needed()
            if blas is None:
                _done = ""
            elif threading.active_count() > 1:
                _last = (f"OpenBLAS runs its {FALLBACK} kernels on this CPU; S2AG left them "
                         "because other Python threads are running: restart Blender with S2AG "
                         f"enabled for its {wanted} kernels")
                return _last
            else:
                _done = _switch(blas, wanted)
        _last = _done
        return _done


def last_line() -> str:
    """What the last `use_cpu_kernels()` call said ("" before any), without trying again."""
    return _last


def _needed() -> tuple[OpenBLAS | None, str | None]:
    """(numpy's OpenBLAS, the kernels to switch it to), or (None, None): nothing to do."""
    if not sys.platform.startswith("linux") or os.environ.get("OPENBLAS_CORETYPE") \
            or os.environ.get(OPT_OUT, "") not in ("", "0"):
        return None, None
    blas = loaded_openblas()
    if blas is None or not blas.can_reselect or blas.core() != FALLBACK:
        return None, None
    wanted = core_for_flags(cpu_flags())
    return (blas, wanted) if wanted else (None, None)


def _switch(blas: OpenBLAS, wanted: str) -> str:
    got = blas.select(wanted)
    if got.lower() == wanted.lower() and products_agree():
        return (f"OpenBLAS did not recognise this CPU and used its {FALLBACK} kernels; it now "
                f"uses its {got} kernels (set {OPT_OUT}=1 to keep {FALLBACK})")
    blas.select(FALLBACK)
    return f"OpenBLAS kept its {FALLBACK} kernels: its {wanted} kernels did not check out"
