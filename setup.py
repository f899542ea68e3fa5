"""Build the compiled kernels (the verifier's, lifedet's) with the package (metadata: pyproject.toml).

The kernels (`verify/abstraction/kernels.c`, `lifedet/native/kernels.c`) are extension
modules built at install time, never compiled at run time nor loaded from a cache folder, so
nothing outside the installed package can plant code the verifier or the solver runs
(docs/security.md). They are optional: where no C compiler exists the install goes on and the
numpy paths run (same numbers, slower). The compile flags are read from each source
(`LIFEDET_CFLAGS:`) and its sha256 is compiled in, so `verify.abstraction.native` and
`lifedet.native` load a library only if it was built from the kernels.c shipped beside it (a
stale editable build falls back to numpy with a warning).
"""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

from setuptools import Extension, setup

HERE = Path(__file__).resolve().parent


def kernels(name: str, source: str, module: str) -> Extension:
    """The extension `name` from the C file `source` (flags from its LIFEDET_CFLAGS line, its
    sha256 compiled in) plus the empty Python module `module` that makes it importable."""
    text = (HERE / source).read_bytes()
    flags = re.search(rb"LIFEDET_CFLAGS:([^*\n]*)", text).group(1).decode().split()
    return Extension(name, sources=[source, module], extra_compile_args=flags,
                     define_macros=[("LIFEDET_KERNEL_DIGEST", f'"{hashlib.sha256(text).hexdigest()}"')],
                     libraries=["m"], optional=True)


setup(ext_modules=[
    kernels("verify.abstraction._kernels", "verify/abstraction/kernels.c", "verify/abstraction/_kernels_module.c"),
    kernels("lifedet.native._kernels", "lifedet/native/kernels.c", "lifedet/native/_kernels_module.c"),
])
