/* An empty Python module, so that the kernels' library (kernels.c, loaded through ctypes by
   verify/abstraction/native.py) is a valid extension module of the package: setuptools builds,
   installs and ships it like any other, and `import verify.abstraction._kernels` works. */
#include <Python.h>

static struct PyModuleDef kernels_module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "The verifier's compiled kernels (C functions called through ctypes; see native.py).",
    -1, NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&kernels_module); }
