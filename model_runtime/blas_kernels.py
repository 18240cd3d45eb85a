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
kernels the CPU's flags allow, then checks a product against numpy's own loops and goes back
to Prescott if anything is off. It does nothing unless all of these hold: Linux (the flags
come from /proc/cpuinfo), an OpenBLAS built with runtime selection, its core is "Prescott",
the user has not set OPENBLAS_CORETYPE, S2AG_KEEP_BLAS_CORE is unset, and the CPU has AVX2
and FMA (Haswell kernels) or AVX-512 (SkylakeX kernels). Call it once, from the main thread,
before any other thread runs BLAS (the add-on's register()): while OpenBLAS re-selects,
a BLAS call in another thread would find no kernels.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys

import numpy as np

FALLBACK = "Prescott"
SKYLAKEX_FLAGS = {"avx512f", "avx512dq", "avx512cd", "avx512bw", "avx512vl"}
HASWELL_FLAGS = {"avx2", "fma"}
OPT_OUT = "S2AG_KEEP_BLAS_CORE"

_done: str | None = None   # what the first call did: the selection runs once per process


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
            found = {m.group(1) for m in re.finditer(r"(/\S*openblas[^/\s]*\.so[^/\s]*)$",
                                                     f.read(), re.MULTILINE)}
            paths = sorted(found, key=lambda p: ("numpy" not in p, p))
    except OSError:
        return None
    for path in paths:
        try:
            return OpenBLAS(path)
        except OSError:
            continue
    return None


def _products_agree() -> bool:
    """A float32 product through BLAS against the same product in float64 (numpy's loops)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((67, 131)).astype(np.float32)
    b = rng.standard_normal((131, 45)).astype(np.float32)
    exact = np.einsum("ij,jk->ik", a.astype(np.float64), b.astype(np.float64))
    return bool(np.allclose(a @ b, exact, rtol=1e-4, atol=1e-4)
                and np.allclose(a[:1] @ b, exact[:1], rtol=1e-4, atol=1e-4))


def use_cpu_kernels() -> str:
    """Switch OpenBLAS from its fallback kernels to the CPU's (see the module docstring).

    Returns what happened, in one line ("" when there was nothing to do). Runs once per
    process; later calls return the first call's line.
    """
    global _done
    if _done is None:
        _done = _switch()
    return _done


def _switch() -> str:
    if not sys.platform.startswith("linux") or os.environ.get("OPENBLAS_CORETYPE") \
            or os.environ.get(OPT_OUT):
        return ""
    blas = loaded_openblas()
    if blas is None or not blas.can_reselect or blas.core() != FALLBACK:
        return ""
    wanted = core_for_flags(cpu_flags())
    if wanted is None:
        return ""
    got = blas.select(wanted)
    if got.lower() == wanted.lower() and _products_agree():
        return (f"OpenBLAS did not recognise this CPU and used its {FALLBACK} kernels; it now "
                f"uses its {got} kernels (set {OPT_OUT}=1 to keep {FALLBACK})")
    blas.select(FALLBACK)
    return f"OpenBLAS kept its {FALLBACK} kernels: its {wanted} kernels did not check out"
