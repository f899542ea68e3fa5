"""An optional compiled kernel for one application of the interval operators (a speed-up only).

The numpy path of `verify.abstraction.iteration` walks every hyperedge through sparse-table
lookups and sparse products; for the λ = 0.935 policy that is 2.7 million hyperedges per
application, 200 applications per bounded property. This module compiles the same loop — per
source cell, per hyperedge, min/max over its target run, the two end sums, then the same
outward rounding — from the C source below with the system compiler (`cc -O2`), once per
source text, into the user cache folder, and calls it through ctypes. Where no compiler is
found (or `LIFEDET_NO_NATIVE=1`) the numpy path runs instead; tests check that the two agree
to rounding and that both are sound. The C code uses only `nextafter` from the C library.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

SOURCE = r"""
#include <math.h>
#include <stdint.h>

/* One application of the lower and upper interval operators to n sources. Hyperedges of
   source i are hptr[i]..hptr[i+1]-1 (local indices); hyperedge h has end probabilities
   plo[h], phi[h] and the target run tgt[ts[h]..ts[h+1]-1]. Results rounded outward. */
void interval_apply(int64_t n, const int64_t *hptr, const int64_t *ts, const int64_t *tgt,
                    const double *plo, const double *phi, const double *L, const double *U,
                    double rel_lo, double rel_hi, double absolute, double *out_lo, double *out_hi)
{
    for (int64_t i = 0; i < n; i++) {
        double alo = 0.0, blo = 0.0, ahi = 0.0, bhi = 0.0;
        int some = 0;
        for (int64_t h = hptr[i]; h < hptr[i + 1]; h++) {
            int64_t t = ts[h], e = ts[h + 1];
            double mlo = L[tgt[t]], mhi = U[tgt[t]];
            for (t = t + 1; t < e; t++) {
                double l = L[tgt[t]], u = U[tgt[t]];
                if (l < mlo) mlo = l;
                if (u > mhi) mhi = u;
            }
            alo += plo[h] * mlo; blo += phi[h] * mlo;
            ahi += plo[h] * mhi; bhi += phi[h] * mhi;
            if (mhi != 0.0) some = 1;
        }
        double lo = alo < blo ? alo : blo;
        double hi = ahi > bhi ? ahi : bhi;
        lo = nextafter(lo * (1.0 - rel_lo) - absolute, -INFINITY);
        out_lo[i] = lo > 0.0 ? lo : 0.0;
        out_hi[i] = some ? nextafter(hi * (1.0 + rel_hi) + absolute, INFINITY) : 0.0;
    }
}
"""

_I64 = np.ctypeslib.ndpointer(dtype=np.int64, flags="C_CONTIGUOUS")
_F64 = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")


def _cache_dir() -> Path:
    env = os.environ.get("LIFEDET_CACHE_DIR")
    if env:
        return Path(env) / "native"
    try:
        import platformdirs

        return Path(platformdirs.user_cache_dir("lifedet")) / "native"
    except ImportError:  # pragma: no cover - platformdirs is a dependency
        return Path(tempfile.gettempdir()) / "lifedet-native"


@lru_cache(maxsize=1)
def kernel():
    """The compiled `interval_apply`, or None (no compiler, a failed build, or disabled)."""
    if os.environ.get("LIFEDET_NO_NATIVE", "") not in ("", "0"):
        return None
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    digest = hashlib.sha256(SOURCE.encode()).hexdigest()[:16]
    folder = _cache_dir()
    lib = folder / f"interval-{digest}.so"
    if not lib.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as d:
                src, out = Path(d) / "interval.c", Path(d) / "interval.so"
                src.write_text(SOURCE)
                r = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-std=c99", "-o", str(out), str(src), "-lm"],
                                   capture_output=True, text=True, timeout=60)
                if r.returncode != 0:
                    return None
                os.replace(out, lib)  # atomic: another process may be building the same file
        except (OSError, subprocess.SubprocessError):
            return None
    try:
        so = ctypes.CDLL(str(lib))
    except OSError:
        return None
    fn = so.interval_apply
    fn.restype = None
    fn.argtypes = [ctypes.c_int64, _I64, _I64, _I64, _F64, _F64, _F64, _F64,
                   ctypes.c_double, ctypes.c_double, ctypes.c_double, _F64, _F64]
    return fn
