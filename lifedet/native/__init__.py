"""Optional compiled kernels of lifedet's own hot loops (a speed-up only: the same numbers).

`kernels.c` (beside this file) is built **with the package** (`setup.py`: the extension
`lifedet.native._kernels`, `-O2 -ffp-contract=off`) and called through ctypes:

* `valid_envelope` — `lifedet.policy.valid_envelope`, the regions of a rule-compliant policy
  (the ruled solver computes one per state after every change; a Python loop over validity
  ends and crossings);
* `dense_instrument` — the informative-instrument branch of `RuledSarsop._dense_backup`
  (per belief and outcome: the posterior, the successor's best valid vector by binary search
  in its valid envelope, the plan's vector and validity);
* `window_plans` — `lifedet.solvers.windows.Windows._after_outcomes` (per level, centre and
  outcome the best child vector valid on the whole image window).

Each computes what its numpy twin computes, operation for operation (tests compare them array
for array). **Trust** (docs/security.md), as for the verifier's kernels: nothing is compiled at
run time or loaded from a cache folder, and a library is used only if the sha256 it was built
with equals that of the kernels.c installed beside it (`load_checked`; a stale editable build
warns and falls back to numpy). `LIFEDET_NO_NATIVE=1` or a missing build: the numpy paths run.
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import os
import warnings
from collections.abc import Callable
from functools import cache, lru_cache
from importlib import resources
from typing import Any

import numpy as np

MODULE = "lifedet.native._kernels"

_I64 = np.ctypeslib.ndpointer(dtype=np.int64, flags="C_CONTIGUOUS")
_F64 = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
_U8 = np.ctypeslib.ndpointer(dtype=np.uint8, flags="C_CONTIGUOUS")
_D, _N = ctypes.c_double, ctypes.c_int64
_P = ctypes.c_void_p  # an array passed by its address (`Arrays`): the hot loops' calls
SIGNATURES: dict[str, tuple] = {
    "valid_envelope": (_N, [_N, _F64, _F64, _F64, _F64, _I64, _N, _F64, _I64, _I64]),
    "dense_instrument": (_N, [_N, _P, _N, _P, _P, _P, _N, _P, _P, _P, _N, _P, _P, _P, _P, _P,
                              _D, _D, _D, _D, _D, _P, _P, _P]),
    "window_plans": (None, [_N, _N, _N, _P, _P, _P, _P, _P, _P, _P, _N, _P, _P, _P, _P, _P, _P, _P,
                            _P, _P, _P, _P, _P, _D, _D, _D, _P, _P, _P]),
}
_KINDS = {"f8": np.float64, "i8": np.int64, "u1": np.uint8}


class Arrays:
    """Arrays handed to the compiled kernels by address, each checked once for its dtype and
    C order (what `ndpointer` checks at every call: 2 µs an argument, a fifth of the ruled
    solver's time on the small calls of its root sweeps). The instance keeps the arrays alive,
    so their addresses stay valid while it exists."""

    def __init__(self, **arrays: tuple[np.ndarray, str]):
        self._keep = []
        for name, (a, kind) in arrays.items():
            a = np.ascontiguousarray(a, dtype=_KINDS[kind])
            self._keep.append(a)
            setattr(self, name, a.ctypes.data)

    def __getattr__(self, name: str) -> int:  # (the addresses are set by name above)
        raise AttributeError(name)

    def __setattr__(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)


class StaleKernels(UserWarning):
    """The compiled kernels were built from another kernels.c than the one installed."""


def disabled() -> bool:
    return os.environ.get("LIFEDET_NO_NATIVE", "") not in ("", "0")


def load_checked(module: str, shipped: str):
    """The ctypes library of the extension `module` if it was built from the source whose sha256
    is `shipped` (its `lifedet_kernel_digest`); None where it is not built or is stale (with a
    `StaleKernels` warning)."""
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin:
        return None
    try:
        lib = ctypes.CDLL(spec.origin)
        fn = lib.lifedet_kernel_digest
    except (OSError, AttributeError):
        return None
    fn.restype, fn.argtypes = ctypes.c_char_p, []
    built = fn().decode("ascii", "replace")
    if built != shipped:
        warnings.warn(f"the compiled kernels ({spec.origin}) were built from another kernels.c "
                      f"(sha256 {built[:12]}…, installed {shipped[:12]}…); using the numpy paths — "
                      "rebuild with `pip install -e .`", StaleKernels, stacklevel=4)
        return None
    return lib


def source_digest() -> str:
    """sha256 of the kernels.c shipped with the package (what the library must be built from)."""
    return hashlib.sha256(resources.files("lifedet.native").joinpath("kernels.c").read_bytes()).hexdigest()


@lru_cache(maxsize=1)
def _library():
    return None if disabled() else load_checked(MODULE, source_digest())


def bind(library: Callable[[], Any], signatures: dict[str, tuple]):
    """`function(name)` for a kernels library (lifedet's, the verifier's): the compiled function
    `name` of `library()` with its ctypes signature from `signatures`, or None where there is no
    library (not built at install, stale, or LIFEDET_NO_NATIVE=1): the numpy path runs. Cached
    (`function.cache_clear()` forgets it)."""
    @cache
    def function(name: str):
        so = library()
        if so is None:
            return None
        fn = getattr(so, name)
        fn.restype, fn.argtypes = signatures[name]
        return fn
    return function


function = bind(lambda: _library(), SIGNATURES)  # (looked up at each call: tests replace it)


def reset() -> None:
    """Forget the loaded library (tests switch LIFEDET_NO_NATIVE)."""
    _library.cache_clear()
    function.cache_clear()
