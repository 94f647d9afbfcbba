/* The compiled angle core (one extension module, rtctl.runtime._anglecore): the
 * angle-synchronous cycle's arithmetic, in three types, each the exact twin of a Python
 * reference that stays the specification and the fallback (no C compiler at install: the
 * Python runs; tests/runtime/test_compiled_core.py checks that the two give the same floats,
 * bit for bit, on the same inputs):
 *
 *   Tracker   (tracker.c)  rtctl.runtime.spindle.SpindleTracker
 *   Player    (player.c)   rtctl.runtime.angle_playback.PlayerCore: a cycle's row
 *                          (OrbitTable.hot_at, RampTable.hot_at at its angle), its learning
 *                          weight, its look-ahead (OrbitTable.column_at, RampTable.column_at)
 *                          and the look-ahead's current setpoints
 *   Bins      (bins.c)     rtctl.runtime.learner.AngleLearner's per-cycle calls:
 *                          corrections_ahead, observe_at's common case, the bins
 *
 * Every expression keeps the Python's order of operations, and the build turns off floating
 * point contraction (-ffp-contract=off, pyproject.toml): a fused multiply-add rounds once where
 * Python rounds twice, and the two would drift apart in the last bit.
 */
#ifndef RTCTL_ANGLECORE_H
#define RTCTL_ANGLECORE_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>

/* The interface's version: rtctl.runtime.compiled refuses a build of another one (an
 * editable install keeps its old build after a pull until it is reinstalled). Bump it with
 * any change of a type's methods, their arguments or what they compute. */
#define ANGLECORE_INTERFACE 2

#define TWO_PI (2.0 * 3.141592653589793)
#define WIN 16              /* rtctl.runtime.spindle.SPEED_WINDOW */
#define NHOT 8              /* rtctl.design.playback.HOT */
#define NCOEF (6 * NHOT)    /* a `_hot_rows` entry */

enum { RAMP_IN = 0, ORBIT = 1, RAMP_OUT = 2, DONE = 3 };

/* Python's float % (the sign of the divisor). */
static inline double py_mod(double vx, double wx)
{
    double mod = fmod(vx, wx);
    if (mod) {
        if ((wx < 0) != (mod < 0))
            mod += wx;
    }
    else
        mod = copysign(0.0, wx);
    return mod;
}

static inline int as_ll(PyObject *o, long long *out)
{
    long long v = PyLong_AsLongLong(o);
    if (v == -1 && PyErr_Occurred())
        return -1;
    *out = v;
    return 0;
}

/* A new tuple (as_tuple) or list of n floats: v[0 .. n-1], or n times `fill` (v NULL). */
static inline PyObject *floats_new(int as_tuple, const double *v, Py_ssize_t n, double fill)
{
    PyObject *out = as_tuple ? PyTuple_New(n) : PyList_New(n);
    if (!out)
        return NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        PyObject *x = PyFloat_FromDouble(v ? v[k] : fill);
        if (!x) {
            Py_DECREF(out);
            return NULL;
        }
        if (as_tuple)
            PyTuple_SET_ITEM(out, k, x);
        else
            PyList_SET_ITEM(out, k, x);
    }
    return out;
}

/* the tracker's state, read by the player's at_cycle */
typedef struct {
    PyObject_HEAD
    long long counts, wrap, half_wrap;
    long long rev, last_n, t_ns, map_ns;
    double theta, omega;
    long long win_t[WIN];
    double win_th[WIN];
    int head, size;
} TrackerObject;

extern PyTypeObject rtctl_TrackerType, rtctl_PlayerType, rtctl_BinsType;

#endif
