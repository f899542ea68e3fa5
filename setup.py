"""Build the verifier's compiled kernels with the package (metadata lives in pyproject.toml).

The kernels (`verify/abstraction/kernels.c`) are an extension module built at install time,
never compiled at run time nor loaded from a cache folder, so nothing outside the installed
package can plant code the verifier runs (docs/security.md). The extension is optional: where no
C compiler exists the install goes on and the verifier uses its numpy paths (same numbers,
slower). The compile flags are read from the source (`LIFEDET_CFLAGS:`) and its sha256 is
compiled in, so `verify.abstraction.native` loads the library only if it was built from the
`kernels.c` it ships with (a stale editable build falls back to numpy with a warning).
"""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

from setuptools import Extension, setup

HERE = Path(__file__).resolve().parent
KERNELS = "verify/abstraction/kernels.c"
text = (HERE / KERNELS).read_bytes()
flags = re.search(rb"LIFEDET_CFLAGS:([^*\n]*)", text).group(1).decode().split()

setup(ext_modules=[Extension(
    "verify.abstraction._kernels",
    sources=[KERNELS, "verify/abstraction/_kernels_module.c"],
    extra_compile_args=flags,
    define_macros=[("LIFEDET_KERNEL_DIGEST", f'"{hashlib.sha256(text).hexdigest()}"')],
    libraries=["m"],
    optional=True,
)])
