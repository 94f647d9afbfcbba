/* Bins: the per-revolution learner's per-cycle calls, the twin of rtctl.runtime.learner
 * AngleLearner's (anglecore.h: why twins). */
#include "anglecore.h"

typedef struct {
    PyObject_HEAD
    long nbins;                  /* N, fixed by _alloc_bins */
    double *tab;                 /* N + 2: the table and its first two entries again */
    double *acc, *wsum;          /* N + 1: Σ w e and Σ w per bin, slot N is bin 0 again */
    double per_rad, x0, x1, last_x;
    char frozen, whole;
    PyObject *rev;               /* the revolution observed (int), or None */
} BinsObject;

static PyObject *Bins_alloc(BinsObject *self, PyObject *arg)
{
    long n = PyLong_AsLong(arg);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    if (n < 1)
        return PyErr_Format(PyExc_ValueError, "a table of %ld bins", n);
    PyMem_Free(self->tab);
    PyMem_Free(self->acc);
    PyMem_Free(self->wsum);
    self->tab = PyMem_Calloc(n + 2, sizeof(double));
    self->acc = PyMem_Calloc(n + 1, sizeof(double));
    self->wsum = PyMem_Calloc(n + 1, sizeof(double));
    if (!self->tab || !self->acc || !self->wsum) {
        self->nbins = 0;
        return PyErr_NoMemory();
    }
    self->nbins = n;
    Py_RETURN_NONE;
}

static int bins_ready(BinsObject *self)
{
    if (self->nbins > 0)
        return 1;
    PyErr_SetString(PyExc_RuntimeError, "the learner's bins are not allocated (_alloc_bins)");
    return 0;
}

static PyObject *Bins_refresh_table(BinsObject *self, PyObject *unused)
{
    if (!bins_ready(self))
        return NULL;
    PyObject *table = PyObject_GetAttrString((PyObject *)self, "table");
    if (!table)
        return NULL;
    PyObject *fast = PySequence_Fast(table, "table");
    Py_DECREF(table);
    if (!fast)
        return NULL;
    long n = self->nbins;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "a table of %zd values for %ld bins",
                     PySequence_Fast_GET_SIZE(fast), n);
        Py_DECREF(fast);
        return NULL;
    }
    for (long i = 0; i < n; i++) {
        double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (v == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return NULL;
        }
        self->tab[i] = v;
    }
    Py_DECREF(fast);
    self->tab[n] = self->tab[0];
    self->tab[n + 1] = self->tab[1 % n];
    Py_RETURN_NONE;
}

static inline double table_at(const BinsObject *s, double x)
{
    long i = (long)x;
    double f = x - (double)i;
    return s->tab[i] * (1.0 - f) + s->tab[i + 1] * f;
}

static PyObject *Bins_corrections_ahead(BinsObject *self, PyObject *const *args, Py_ssize_t n)
{
    double phi, step, weight = 1.0;
    Py_ssize_t count;
    if (n < 3 || n > 4) {
        PyErr_SetString(PyExc_TypeError,
                        "corrections_ahead(phi_rad, step_rad, count, weight=1.0)");
        return NULL;
    }
    phi = PyFloat_AsDouble(args[0]);
    if (phi == -1.0 && PyErr_Occurred())
        return NULL;
    step = PyFloat_AsDouble(args[1]);
    if (step == -1.0 && PyErr_Occurred())
        return NULL;
    count = PyLong_AsSsize_t(args[2]);
    if (count == -1 && PyErr_Occurred())
        return NULL;
    if (count < 0)
        count = 0;
    if (n == 4) {
        weight = PyFloat_AsDouble(args[3]);
        if (weight == -1.0 && PyErr_Occurred())
            return NULL;
    }
    if (!bins_ready(self))
        return NULL;
    if (weight <= 0.0)
        return floats_new(0, NULL, count, 0.0);
    double per = self->per_rad, nb = (double)self->nbins;
    double x0 = phi * per, dx = step * per;
    double end = x0 + (double)count * dx;
    if (!(-INFINITY < end && end < INFINITY))          /* an unknown angle: NaN */
        return floats_new(0, NULL, count, NAN);
    PyObject *out = PyList_New(count);
    if (!out)
        return NULL;
    for (Py_ssize_t k = 1; k <= count; k++) {
        double x = py_mod(x0 + (double)k * dx, nb);
        PyObject *v = PyFloat_FromDouble(weight * table_at(self, x));
        if (!v) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, k - 1, v);
    }
    return out;
}

static PyObject *Bins_correction_at(BinsObject *self, PyObject *args)
{
    double phi, weight = 1.0;
    if (!PyArg_ParseTuple(args, "d|d", &phi, &weight))
        return NULL;
    if (!bins_ready(self))
        return NULL;
    if (weight <= 0.0)
        return PyFloat_FromDouble(0.0);
    double x = py_mod(phi * self->per_rad, (double)self->nbins);
    if (x != x)                                         /* the Python's int(nan) */
        return PyErr_Format(PyExc_ValueError, "cannot convert float NaN to integer");
    return PyFloat_FromDouble(weight * table_at(self, x));
}

static void bins_add(BinsObject *s, long i, double f, double e)
{
    s->acc[i] += (1.0 - f) * e;
    s->wsum[i] += 1.0 - f;
    s->acc[i + 1] += f * e;
    s->wsum[i + 1] += f;
}

static PyObject *Bins_add(BinsObject *self, PyObject *args)
{
    long i;
    double f, e;
    if (!PyArg_ParseTuple(args, "ldd", &i, &f, &e))
        return NULL;
    if (!bins_ready(self))
        return NULL;
    if (i < 0 || i >= self->nbins)
        return PyErr_Format(PyExc_IndexError, "bin %ld of %ld", i, self->nbins);
    bins_add(self, i, f, e);
    Py_RETURN_NONE;
}

static PyObject *Bins_observe_at(BinsObject *self, PyObject *const *args, Py_ssize_t n)
{
    if (n != 3) {
        PyErr_SetString(PyExc_TypeError, "observe_at(phi_rad, r_m, y_m)");
        return NULL;
    }
    if (self->frozen)
        Py_RETURN_NONE;
    if (!bins_ready(self))
        return NULL;
    double phi = PyFloat_AsDouble(args[0]);
    if (phi == -1.0 && PyErr_Occurred())
        return NULL;
    double x_abs = phi * self->per_rad;
    if (args[2] != Py_None) {
        double r = PyFloat_AsDouble(args[1]);
        if (r == -1.0 && PyErr_Occurred())
            return NULL;
        double y = PyFloat_AsDouble(args[2]);
        if (y == -1.0 && PyErr_Occurred())
            return NULL;
        double e = r - y;
        double d = x_abs - self->last_x;
        /* the common case, inside the revolution being observed: NaN fails every test */
        if (self->x0 <= x_abs && x_abs < self->x1 && -2.0 <= d && d <= 2.0
            && e - e == 0.0) {
            self->last_x = x_abs;
            double x = x_abs - self->x0;
            long i = (long)x;
            bins_add(self, i, x - (double)i, e);
            Py_RETURN_NONE;
        }
    }
    PyObject *xo = PyFloat_FromDouble(x_abs);
    if (!xo)
        return NULL;
    PyObject *res = PyObject_CallMethod((PyObject *)self, "_observe_edge", "OOO", xo, args[1],
                                        args[2]);
    Py_DECREF(xo);
    return res;
}

static PyObject *Bins_restart(BinsObject *self, PyObject *rev)
{
    if (!bins_ready(self))
        return NULL;
    long n = self->nbins;
    for (long i = 0; i <= n; i++)
        self->acc[i] = self->wsum[i] = 0.0;
    if (rev == Py_None) {
        self->last_x = self->x0 = self->x1 = NAN;
    }
    else {
        long long r = PyLong_AsLongLong(rev);
        if (r == -1 && PyErr_Occurred())
            return NULL;
        self->x0 = (double)(r * n);
        self->x1 = self->x0 + (double)n;
    }
    Py_INCREF(rev);
    Py_XSETREF(self->rev, rev);
    self->whole = 0;
    Py_RETURN_NONE;
}

static PyObject *Bins_get_acc(BinsObject *self, void *unused)
{
    return bins_ready(self) ? floats_new(0, self->acc, self->nbins + 1, 0.0) : NULL;
}

static PyObject *Bins_get_wsum(BinsObject *self, void *unused)
{
    return bins_ready(self) ? floats_new(0, self->wsum, self->nbins + 1, 0.0) : NULL;
}

static PyObject *Bins_get_tab(BinsObject *self, void *unused)
{
    return bins_ready(self) ? floats_new(0, self->tab, self->nbins + 2, 0.0) : NULL;
}

static int Bins_traverse(BinsObject *self, visitproc visit, void *arg)
{
    Py_VISIT(self->rev);
    return 0;
}

static int Bins_clear(BinsObject *self)
{
    Py_CLEAR(self->rev);
    return 0;
}

static void Bins_dealloc(BinsObject *self)
{
    /* a Python subclass's dealloc releases its own type after this */
    PyTypeObject *tp = Py_TYPE(self);
    PyObject_GC_UnTrack(self);
    Bins_clear(self);
    PyMem_Free(self->tab);
    PyMem_Free(self->acc);
    PyMem_Free(self->wsum);
    tp->tp_free((PyObject *)self);
}

static PyObject *Bins_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    BinsObject *self = (BinsObject *)type->tp_alloc(type, 0);
    if (!self)
        return NULL;
    self->x0 = self->x1 = self->last_x = self->per_rad = NAN;
    Py_INCREF(Py_None);
    self->rev = Py_None;
    return (PyObject *)self;
}

static PyMethodDef Bins_methods[] = {
    {"_alloc_bins", (PyCFunction)Bins_alloc, METH_O, "_alloc_bins(N): the table's bins"},
    {"refresh_table", (PyCFunction)Bins_refresh_table, METH_NOARGS,
     "The lookup of `table` (AngleLearner.refresh_table)"},
    {"corrections_ahead", (PyCFunction)(void (*)(void))Bins_corrections_ahead, METH_FASTCALL,
     "corrections_ahead(phi_rad, step_rad, count, weight=1.0) (AngleLearner)"},
    {"correction_at", (PyCFunction)Bins_correction_at, METH_VARARGS,
     "correction_at(phi_rad, weight=1.0) (AngleLearner)"},
    {"observe_at", (PyCFunction)(void (*)(void))Bins_observe_at, METH_FASTCALL,
     "observe_at(phi_rad, r_m, y_m): the common case here, the rest in _observe_edge"},
    {"_add", (PyCFunction)Bins_add, METH_VARARGS, "_add(i, f, e): e into bins i, i + 1"},
    {"_restart", (PyCFunction)Bins_restart, METH_O, "_restart(rev or None)"},
    {NULL}};

static PyMemberDef Bins_members[] = {
    {"frozen", T_BOOL, offsetof(BinsObject, frozen), 0, "no more learning (FAULT)"},
    {"_whole", T_BOOL, offsetof(BinsObject, whole), 0, "the revolution began at its start"},
    {"_per_rad", T_DOUBLE, offsetof(BinsObject, per_rad), 0, "bins per radian"},
    {"_x0", T_DOUBLE, offsetof(BinsObject, x0), 0, "the revolution's first bin position"},
    {"_x1", T_DOUBLE, offsetof(BinsObject, x1), 0, "... and its end"},
    {"_last_x", T_DOUBLE, offsetof(BinsObject, last_x), 0, "the last sample's bin position"},
    {"_rev", T_OBJECT, offsetof(BinsObject, rev), READONLY, "the revolution observed"},
    {NULL}};

static PyGetSetDef Bins_getset[] = {
    {"_acc", (getter)Bins_get_acc, NULL, "Σ w e per bin (a copy)", NULL},
    {"_wsum", (getter)Bins_get_wsum, NULL, "Σ w per bin (a copy)", NULL},
    {"_tab", (getter)Bins_get_tab, NULL, "the lookup (a copy)", NULL},
    {NULL}};

PyTypeObject rtctl_BinsType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "rtctl.runtime._anglecore.Bins",
    .tp_doc = "The per-revolution learner's bins (rtctl.runtime.learner.AngleLearner's per-cycle calls).",
    .tp_basicsize = sizeof(BinsObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = Bins_new,
    .tp_dealloc = (destructor)Bins_dealloc,
    .tp_traverse = (traverseproc)Bins_traverse,
    .tp_clear = (inquiry)Bins_clear,
    .tp_methods = Bins_methods,
    .tp_members = Bins_members,
    .tp_getset = Bins_getset,
};
