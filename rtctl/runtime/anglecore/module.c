/* The module rtctl.runtime._anglecore: its three types (anglecore.h). */
#include "anglecore.h"

static struct PyModuleDef anglecore_module = {
    PyModuleDef_HEAD_INIT, "_anglecore",
    "The angle-synchronous cycle's arithmetic, compiled (twins of Python references).", -1,
    NULL};

PyMODINIT_FUNC PyInit__anglecore(void)
{
    if (PyType_Ready(&rtctl_TrackerType) < 0 || PyType_Ready(&rtctl_PlayerType) < 0
        || PyType_Ready(&rtctl_BinsType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&anglecore_module);
    if (!m)
        return NULL;
    Py_INCREF(&rtctl_TrackerType);
    Py_INCREF(&rtctl_PlayerType);
    Py_INCREF(&rtctl_BinsType);
    if (PyModule_AddObject(m, "Tracker", (PyObject *)&rtctl_TrackerType) < 0
        || PyModule_AddObject(m, "Player", (PyObject *)&rtctl_PlayerType) < 0
        || PyModule_AddObject(m, "Bins", (PyObject *)&rtctl_BinsType) < 0
        || PyModule_AddIntConstant(m, "INTERFACE", ANGLECORE_INTERFACE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
