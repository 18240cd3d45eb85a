# SPDX-License-Identifier: GPL-3.0-or-later
"""blas_kernels: numpy's OpenBLAS moved off its fallback kernels when the CPU allows better.

The switch changes process-wide state, so each case runs in a fresh interpreter; this test
process keeps whatever OpenBLAS chose at load time and serves as the "before".
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from model_runtime import blas_kernels

REPO = Path(__file__).resolve().parents[1]

CHILD = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from model_runtime import blas_kernels
line = blas_kernels.use_cpu_kernels()
blas = blas_kernels.loaded_openblas()
out = {"line": line, "again": blas_kernels.use_cpu_kernels(),
       "core": blas.core() if blas else None}
if len(sys.argv) > 2:   # the numpy engine on the parity fixture, under the kernels now in use
    from model_runtime.config import preset, tcn_aliases
    from model_runtime.engine_numpy import NumpyGenerator
    d = np.load(sys.argv[2])
    fx = {k: d[k] for k in d.files}
    aliases = tcn_aliases(preset("paper"))
    params = {k[6:]: v for k, v in fx.items() if k.startswith("param/") and k[6:] not in aliases}
    gen = NumpyGenerator(preset("paper"), params)
    dir_vec = gen.forward(fx["in/pre_seq"], fx["in/text"], fx["in/mfcc"], fx["in/vid_indices"],
                          fx["in/eps"])[0]
    out["parity_max_abs"] = float(np.abs(dir_vec - fx["out/dir_vec"]).max())
print("RESULT:" + json.dumps(out))
"""


def _child(*args, **env):
    environ = {k: v for k, v in os.environ.items()
               if k not in ("OPENBLAS_CORETYPE", blas_kernels.OPT_OUT)}
    environ.update(env)
    proc = subprocess.run([sys.executable, "-c", CHILD, str(REPO), *map(str, args)],
                          capture_output=True, text=True, env=environ, timeout=120)
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT:"))
    return json.loads(line[len("RESULT:"):])


def _here():
    """(the core OpenBLAS chose at load time here, the core these CPU flags allow)."""
    blas = blas_kernels.loaded_openblas()
    if blas is None:
        pytest.fail("numpy's OpenBLAS was not found in /proc/self/maps")
    return blas.core(), blas_kernels.core_for_flags(blas_kernels.cpu_flags())


def test_core_for_flags():
    skx = {"sse2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512cd", "avx512bw",
           "avx512vl"}
    assert blas_kernels.core_for_flags(skx) == "SkylakeX"
    assert blas_kernels.core_for_flags(skx - {"avx512bw"}) == "Haswell"
    assert blas_kernels.core_for_flags({"sse2", "avx", "avx2", "fma"}) == "Haswell"
    assert blas_kernels.core_for_flags({"sse2", "avx", "avx2"}) is None
    assert blas_kernels.core_for_flags(set()) is None


def test_cpu_flags_and_maps_parsing(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel\t\t: 207\nflags\t\t: fpu sse2 avx2 fma\n\n"
                    "processor\t: 1\nflags\t\t: fpu sse2 avx2 fma\n")
    assert blas_kernels.cpu_flags(str(info)) == {"fpu", "sse2", "avx2", "fma"}
    assert blas_kernels.cpu_flags(str(tmp_path / "missing")) == set()
    maps = tmp_path / "maps"
    maps.write_text("7f00-7f01 r-xp 00000000 08:01 1 /nowhere/libopenblas64_p-r0.so\n")
    assert blas_kernels.loaded_openblas(str(maps)) is None   # not loadable: not a library
    real = blas_kernels.loaded_openblas()
    assert real is not None and "openblas" in Path(real.path).name and real.core()


def test_switches_off_the_fallback_and_the_engine_still_matches_the_reference(
        reference_dir):
    before, wanted = _here()
    r = _child(reference_dir / "s2ag_parity.npz")
    if before == blas_kernels.FALLBACK and wanted is not None:
        assert r["core"] == wanted
        assert f"now uses its {wanted} kernels" in r["line"]
    else:   # nothing to mend on this machine: nothing changes
        assert r["line"] == "" and r["core"] == before
    assert r["again"] == r["line"]           # once per process
    assert r["parity_max_abs"] <= 1e-5       # the same numbers under the new kernels


def test_leaves_an_explicit_choice_alone():
    before, _ = _here()
    opted_out = _child(**{blas_kernels.OPT_OUT: "1"})
    assert opted_out["line"] == "" and opted_out["core"] == before
    forced = _child(OPENBLAS_CORETYPE="Prescott")
    assert forced["line"] == "" and forced["core"] == "Prescott"


def test_products_check_passes_under_the_current_kernels():
    assert blas_kernels._products_agree()
    a = np.ones((3, 5), np.float32)
    assert np.array_equal(a @ a.T, np.full((3, 3), 5, np.float32))
