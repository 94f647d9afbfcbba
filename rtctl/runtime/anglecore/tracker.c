/* Tracker: the twin of rtctl.runtime.spindle.SpindleTracker (anglecore.h: why twins). */
#include "anglecore.h"


static void tracker_reset(TrackerObject *s)
{
    s->rev = 0;
    s->last_n = -1;
    s->theta = NAN;
    s->t_ns = 0;
    s->map_ns = 0;
    s->head = s->size = 0;
    s->omega = NAN;
}

static int Tracker_init(TrackerObject *self, PyObject *args, PyObject *kw)
{
    static char *names[] = {"counts_per_rev", "revolution_wrap", NULL};
    long long counts, wrap;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "LL", names, &counts, &wrap))
        return -1;
    if (counts <= 0 || wrap <= 0) {
        PyErr_SetString(PyExc_ValueError, "counts_per_rev and revolution_wrap must be > 0");
        return -1;
    }
    self->counts = counts;
    self->wrap = wrap;
    self->half_wrap = wrap / 2;
    tracker_reset(self);
    return 0;
}

static PyObject *Tracker_reset(TrackerObject *self, PyObject *unused)
{
    tracker_reset(self);
    Py_RETURN_NONE;
}

static PyObject *Tracker_sample(TrackerObject *self, PyObject *const *args, Py_ssize_t n)
{
    long long count, revolution, t, map = 0;
    if (n < 3 || n > 4) {
        PyErr_SetString(PyExc_TypeError,
                        "sample(count, revolution, t_sample_ns, map_ns=0) takes 3 or 4 arguments");
        return NULL;
    }
    if (as_ll(args[0], &count) || as_ll(args[1], &revolution) || as_ll(args[2], &t)
        || (n == 4 && as_ll(args[3], &map)))
        return NULL;
    if (self->last_n < 0)
        self->rev = 0;
    else {
        if (t <= self->t_ns)
            return PyFloat_FromDouble(self->theta);      /* the same sample again */
        long long step = (revolution - self->last_n) % self->wrap;
        if (step < 0)
            step += self->wrap;
        if (step > self->half_wrap)
            step -= self->wrap;
        self->rev += step;
    }
    self->map_ns = map;
    self->last_n = revolution;
    double theta = TWO_PI * ((double)self->rev + (double)count / (double)self->counts);
    self->theta = theta;
    self->t_ns = t;
    int slot;
    if (self->size < WIN)
        slot = (self->head + self->size++) % WIN;
    else {
        slot = self->head;
        self->head = (self->head + 1) % WIN;
    }
    self->win_t[slot] = t;
    self->win_th[slot] = theta;
    long long t0 = self->win_t[self->head];
    if (t0 != t)
        self->omega = (theta - self->win_th[self->head]) / ((double)(t - t0) * 1e-9);
    return PyFloat_FromDouble(theta);
}

static PyObject *Tracker_angle_at(TrackerObject *self, PyObject *arg)
{
    long long t;
    if (as_ll(arg, &t))
        return NULL;
    return PyFloat_FromDouble(self->theta
                              + self->omega * (double)(t - self->map_ns - self->t_ns) * 1e-9);
}

static PyObject *Tracker_known(TrackerObject *self, void *unused)
{
    return PyBool_FromLong(!isnan(self->omega));
}

static PyMethodDef Tracker_methods[] = {
    {"sample", (PyCFunction)(void (*)(void))Tracker_sample, METH_FASTCALL,
     "sample(count, revolution, t_sample_ns, map_ns=0) -> θ (rad) (SpindleTracker.sample)"},
    {"angle_at", (PyCFunction)Tracker_angle_at, METH_O, "θ̂(t) (rad) (SpindleTracker.angle_at)"},
    {"reset", (PyCFunction)Tracker_reset, METH_NOARGS, "forget every sample"},
    {NULL}};

static PyMemberDef Tracker_members[] = {
    {"counts", T_LONGLONG, offsetof(TrackerObject, counts), READONLY, "encoder counts a turn"},
    {"wrap", T_LONGLONG, offsetof(TrackerObject, wrap), READONLY, "revolution counter's wrap"},
    {"omega", T_DOUBLE, offsetof(TrackerObject, omega), READONLY, "speed (rad/s), NaN unknown"},
    {"_theta", T_DOUBLE, offsetof(TrackerObject, theta), READONLY, "last sample's θ (rad)"},
    {"_t_ns", T_LONGLONG, offsetof(TrackerObject, t_ns), READONLY, "its instant (sensor ns)"},
    {"_map_ns", T_LONGLONG, offsetof(TrackerObject, map_ns), READONLY, "its map to the loop"},
    {NULL}};

static PyGetSetDef Tracker_getset[] = {
    {"known", (getter)Tracker_known, NULL, "angle and speed estimated", NULL},
    {NULL}};

PyTypeObject rtctl_TrackerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "rtctl.runtime._anglecore.Tracker",
    .tp_doc = "Unwrapped spindle angle and speed (rtctl.runtime.spindle.SpindleTracker).",
    .tp_basicsize = sizeof(TrackerObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Tracker_init,
    .tp_methods = Tracker_methods,
    .tp_members = Tracker_members,
    .tp_getset = Tracker_getset,
};
