"""Optional compiled kernels for the verifier's hot loops (a speed-up only: same numbers).

The numpy paths of `verify.abstraction` walk millions of hyperedges with array temporaries;
for the λ = 0.935 policy that is 2.7 million hyperedges per application of the interval
operators, tens of applications per property. The C code in `kernels.c` (beside this file)
is built **with the package** (`setup.py`: the extension `verify.abstraction._kernels`,
`-O2 -ffp-contract=off`) and called through ctypes:

* the interval operators (a block of copied hyperedges, cells read in place, the nodes of a
  counter product read from its base) — per source cell, per hyperedge, min/max over its
  target run, the two end sums, then the same outward rounding;
* an instrument's outcome hyperedges when the abstraction is built (`expand_outcomes`);
* forward reachability (of an abstraction or its counter product), backward reachability,
  "does a hyperedge's run meet a cell set", and Tarjan's components with their heights in the
  condensation (the sweep order of the unbounded iteration).

Each computes what its numpy twin computes, operation for operation (tests compare them array
for array). **Trust** (docs/security.md): nothing is compiled at run time and nothing is loaded
from a cache folder, so a shared or CI cache cannot plant a kernel; the library is loaded only
if the sha256 it was built with equals that of the `kernels.c` installed beside it (a stale
editable build warns and falls back to numpy). Independently of how the kernels were built,
every result the verifier decides on is checked (`verify.abstraction.checks`). Where the
extension was not built (no compiler at install time) or `LIFEDET_NO_NATIVE=1`, the numpy paths
run. The calls release the interpreter lock (ctypes), so z3's background queries run beside
them.
"""
from __future__ import annotations

import ctypes
import hashlib
from functools import lru_cache
from importlib import resources

import numpy as np

from lifedet.native import StaleKernels, bind, disabled, load_checked  # noqa: F401  (StaleKernels: tests)

_I64 = np.ctypeslib.ndpointer(dtype=np.int64, flags="C_CONTIGUOUS")
_F64 = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
_I8 = np.ctypeslib.ndpointer(dtype=np.int8, flags="C_CONTIGUOUS")
_I32 = np.ctypeslib.ndpointer(dtype=np.int32, flags="C_CONTIGUOUS")
_U8 = np.ctypeslib.ndpointer(dtype=np.uint8, flags="C_CONTIGUOUS")


MODULE = "verify.abstraction._kernels"


def source_digest() -> str:
    """sha256 of the kernels.c shipped with the package (what the library must be built from)."""
    return hashlib.sha256(resources.files("verify.abstraction").joinpath("kernels.c").read_bytes()).hexdigest()


@lru_cache(maxsize=1)
def _library():
    """The compiled library built with the package, or None (not built, stale, or disabled)."""
    return None if disabled() else load_checked(MODULE, source_digest())


def available() -> bool:
    """Whether the compiled kernels are in use (reported in the verdict JSON's provenance)."""
    return _library() is not None


_D, _N = ctypes.c_double, ctypes.c_int64
_APPLY_TAIL = [_F64, _F64, _F64, _F64, _D, _D, _D, _F64, _F64]  # plo, phi, L, U, rounding, out
# (result type, argument types) of every function of kernels.c that Python calls
SIGNATURES: dict[str, tuple] = {
    "interval_apply": (None, [_N, _I64, _I32, _I32] + _APPLY_TAIL),
    "interval_apply_cells": (None, [_N, _I64, _I64, _I32, _I32] + _APPLY_TAIL),
    "interval_apply_product": (None, [_N, _I64, _N, _N, _I64, _I8, _I32, _I32] + _APPLY_TAIL),
    "reach": (_N, [_N, _I64, _N, _N, _I64, ctypes.c_void_p, _I32, _I32, _U8, _I64]),
    "reach_back": (None, [_N, _I64, _I32, _I32, _I64, _I32, _U8, _I64]),
    "runs_any": (None, [_N, _I64, _I32, _I32, _U8, _U8]),
    "scc_heights": (_N, [_N, _I64, _I32, _I32, _U8, _U8, _I32, _I32, _U8, _I32, _I32, _I32, _I32,
                         _I64, _I64, _U8]),
    "expand_outcomes": (_N, [_N, _I64, _I64, _F64, _F64, _I64, _F64, _F64, _F64, _F64, _N, _F64,
                             _F64, _F64, _D, _N, _I32, _I32, _F64, _F64, _I64, _I64]),
}


# the compiled function `name` of kernels.c, or None: the numpy path runs (`lifedet.native.bind`)
function = bind(lambda: _library(), SIGNATURES)  # (`_library` looked up at each call: tests replace it)


def reset() -> None:
    """Forget the loaded library (tests switch LIFEDET_NO_NATIVE)."""
    _library.cache_clear()
    function.cache_clear()
