# SPDX-License-Identifier: GPL-3.0-or-later
"""blas_kernels: numpy's OpenBLAS moved off its fallback kernels when the CPU allows better.

The switch changes process-wide state, so each case runs in a fresh interpreter. Where
OpenBLAS picks good kernels on its own, the fallback is forced at load time
(OPENBLAS_CORETYPE=Prescott, then unset inside the child before the call), so the switch
itself is exercised on any Linux machine with AVX2 or AVX-512.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from model_runtime import blas_kernels

REPO = Path(__file__).resolve().parents[1]

CHILD = """
import json, os, sys, threading
import numpy as np
sys.path.insert(0, sys.argv[1])
from model_runtime import blas_kernels
mode = sys.argv[2]
if mode in ("unset", "thread"):   # loaded on Prescott; the call sees no user choice
    del os.environ["OPENBLAS_CORETYPE"]
out = {"before": blas_kernels.current_core()}
if mode == "thread":  # another Python thread is alive: no switch yet, then one once it ends
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    out["with_thread"] = blas_kernels.use_cpu_kernels()
    out["core_with_thread"] = blas_kernels.current_core()
    stop.set()
    other.join()
out["line"] = blas_kernels.use_cpu_kernels()
out["again"] = blas_kernels.use_cpu_kernels()
out["last_line"] = blas_kernels.last_line()
out["core"] = blas_kernels.current_core()
out["products_agree"] = blas_kernels.products_agree()
if len(sys.argv) > 3:   # the numpy engine on the parity fixture, under the kernels now in use
    from model_runtime.config import preset, tcn_aliases
    from model_runtime.engine_numpy import NumpyGenerator
    d = np.load(sys.argv[3])
    fx = {k: d[k] for k in d.files}
    aliases = tcn_aliases(preset("paper"))
    params = {k[6:]: v for k, v in fx.items() if k.startswith("param/") and k[6:] not in aliases}
    gen = NumpyGenerator(preset("paper"), params)
    dir_vec = gen.forward(fx["in/pre_seq"], fx["in/text"], fx["in/mfcc"], fx["in/vid_indices"],
                          fx["in/eps"])[0]
    out["parity_max_abs"] = float(np.abs(dir_vec - fx["out/dir_vec"]).max())
print("RESULT:" + json.dumps(out))
"""


def _child(mode="plain", *args, **env):
    environ = {k: v for k, v in os.environ.items()
               if k not in ("OPENBLAS_CORETYPE", blas_kernels.OPT_OUT)}
    environ.update(env)
    if mode in ("unset", "thread"):
        environ["OPENBLAS_CORETYPE"] = blas_kernels.FALLBACK
    proc = subprocess.run([sys.executable, "-c", CHILD, str(REPO), mode, *map(str, args)],
                          capture_output=True, text=True, env=environ, timeout=120)
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT:"))
    return json.loads(line[len("RESULT:"):])


def _wanted():
    """The kernels a switch should pick here, or None where there is nothing to switch (no
    OpenBLAS with runtime selection, not Linux, a CPU without AVX2)."""
    blas = blas_kernels.loaded_openblas()
    if blas is None or not blas.can_reselect or not sys.platform.startswith("linux"):
        return None
    return blas_kernels.core_for_flags(blas_kernels.cpu_flags())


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
    # a folder with a space in its name (Blender unpacked under "My Apps") is read whole
    spaced = tmp_path / "My Apps"
    spaced.mkdir()
    (spaced / Path(real.path).name).symlink_to(real.path)
    maps.write_text(f"7f00-7f01 r-xp 00000000 08:01 1 {spaced / Path(real.path).name}\n"
                    "7f02-7f03 r--p 00000000 00:00 0 \n")
    found = blas_kernels.loaded_openblas(str(maps))
    assert found is not None and found.path == str(spaced / Path(real.path).name)


def test_switches_off_the_fallback_and_the_engine_still_matches_the_reference(
        reference_dir):
    wanted = _wanted()
    r = _child("unset", reference_dir / "s2ag_parity.npz")
    assert r["before"] == (blas_kernels.FALLBACK if r["before"] is not None else None)
    if wanted is not None:
        assert r["core"] == wanted
        assert f"now uses its {wanted} kernels" in r["line"]
    else:   # nothing this machine's OpenBLAS can switch to: nothing changes
        assert r["line"] == "" and r["core"] == r["before"]
    assert r["again"] == r["line"] == r["last_line"]   # once per process
    assert r["products_agree"]                          # float32 and float64, new kernels
    assert r["parity_max_abs"] <= 1e-5                  # the same numbers under them


def test_waits_while_other_python_threads_run():
    wanted = _wanted()
    r = _child("thread")
    if wanted is None:
        assert r["with_thread"] == "" and r["line"] == ""
        return
    assert "other Python threads are running" in r["with_thread"]
    assert r["core_with_thread"] == blas_kernels.FALLBACK   # untouched while the thread ran
    assert r["core"] == wanted and f"now uses its {wanted} kernels" in r["line"]


def test_leaves_an_explicit_choice_alone():
    forced = _child(OPENBLAS_CORETYPE="Prescott")
    assert forced["line"] == "" and forced["core"] == forced["before"]
    assert forced["core"] in ("Prescott", None)
    plain = _child()   # what OpenBLAS chose by itself is kept when the user opts out
    opted_out = _child(**{blas_kernels.OPT_OUT: "1"})
    assert opted_out["line"] == "" and opted_out["core"] == plain["before"]
    assert _child(**{blas_kernels.OPT_OUT: "0"})["line"] == plain["line"]   # "0" is not opt-out


def test_products_check_passes_here():
    assert blas_kernels.products_agree()
    a = np.ones((3, 5), np.float32)
    assert np.array_equal(a @ a.T, np.full((3, 3), 5, np.float32))
