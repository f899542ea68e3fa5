/* An empty Python module, so that the kernels' library (kernels.c, loaded through ctypes by
   lifedet/native/__init__.py) is a valid extension module of the package: setuptools builds,
   installs and ships it like any other, and `import lifedet.native._kernels` works. */
#include <Python.h>

static struct PyModuleDef kernels_module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "lifedet's compiled kernels (C functions called through ctypes; see lifedet/native/__init__.py).",
    -1, NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&kernels_module); }
