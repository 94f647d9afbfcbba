/* Player: the twin of rtctl.runtime.angle_playback.PlayerCore (a cycle's row, its learning
 * weight, its look-ahead; anglecore.h: why twins). */
#include "anglecore.h"

typedef struct {
    long n;          /* rows */
    double step;     /* ramps: the refined step (rad) */
    double *rows;    /* n × NCOEF */
} Ramp;

typedef struct {
    PyObject_HEAD
    TrackerObject *tracker;
    int phase;
    double phi, sigma, step_rad, theta0, phi_out;
    PyObject *row;
    /* fixed by _setup */
    double omega0, dt_s, band_tol, ramp_out_rad, phi_switch, feed;
    int n_sec;
    long n_theta;
    double per_rad;
    double *orbit;   /* n_sec × (n_theta + 1) × NCOEF */
    double *z;       /* n_sec */
    Ramp rin, rout;
    PyObject *nan_row;
} PlayerObject;

static int rows_into(PyObject *seq, long want, double *out, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    if (want >= 0 && n != want) {
        PyErr_Format(PyExc_ValueError, "%s: %zd rows, expected %ld", what, n, want);
        Py_DECREF(fast);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *r = PySequence_Fast(PySequence_Fast_GET_ITEM(fast, i), what);
        if (!r) {
            Py_DECREF(fast);
            return -1;
        }
        if (PySequence_Fast_GET_SIZE(r) != NCOEF) {
            PyErr_Format(PyExc_ValueError, "%s: a row of %zd values, expected %d", what,
                         PySequence_Fast_GET_SIZE(r), NCOEF);
            Py_DECREF(r);
            Py_DECREF(fast);
            return -1;
        }
        for (int c = 0; c < NCOEF; c++) {
            double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(r, c));
            if (v == -1.0 && PyErr_Occurred()) {
                Py_DECREF(r);
                Py_DECREF(fast);
                return -1;
            }
            out[i * NCOEF + c] = v;
        }
        Py_DECREF(r);
    }
    Py_DECREF(fast);
    return 0;
}

static int ramp_setup(Ramp *rp, PyObject *rows, double step)
{
    Py_ssize_t n = PySequence_Size(rows);
    if (n < 1) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "a ramp needs at least one row");
        return -1;
    }
    PyMem_Free(rp->rows);
    rp->rows = PyMem_Malloc(sizeof(double) * NCOEF * n);
    if (!rp->rows) {
        PyErr_NoMemory();
        return -1;
    }
    rp->n = (long)n;
    rp->step = step;
    return rows_into(rows, rp->n, rp->rows, "ramp rows");
}

/* _setup(tracker, orbit_rows, section_z, per_rad, ramp_in_rows, ramp_in_step, ramp_out_rows,
 *        ramp_out_step, phi_switch, feed_m_per_rev, omega0, dt_s, band_tol, ramp_out_rad) */
static PyObject *Player_setup(PlayerObject *self, PyObject *args)
{
    PyObject *tracker, *orbit, *zs, *rin, *rout;
    double per_rad, step_in, step_out;
    if (!PyArg_ParseTuple(args, "O!OOdOdOddddddd", &rtctl_TrackerType, &tracker, &orbit, &zs,
                          &per_rad, &rin, &step_in, &rout, &step_out, &self->phi_switch,
                          &self->feed, &self->omega0, &self->dt_s, &self->band_tol,
                          &self->ramp_out_rad))
        return NULL;
    Py_ssize_t n_sec = PySequence_Size(orbit);
    Py_ssize_t n_z = PySequence_Size(zs);
    if (n_sec < 1 || n_z != n_sec) {
        if (!PyErr_Occurred())
            PyErr_Format(PyExc_ValueError, "%zd orbit sections and %zd section positions",
                         n_sec, n_z);
        return NULL;
    }
    PyObject *sec0 = PySequence_GetItem(orbit, 0);
    if (!sec0)
        return NULL;
    Py_ssize_t rows = PySequence_Size(sec0);
    Py_DECREF(sec0);
    if (rows < 2)
        return PyErr_Occurred() ? NULL
                                : PyErr_Format(PyExc_ValueError, "an orbit of %zd rows", rows);
    self->n_sec = (int)n_sec;
    self->n_theta = (long)rows - 1;
    self->per_rad = per_rad;
    PyMem_Free(self->orbit);
    PyMem_Free(self->z);
    self->orbit = PyMem_Malloc(sizeof(double) * NCOEF * rows * n_sec);
    self->z = PyMem_Malloc(sizeof(double) * n_sec);
    if (!self->orbit || !self->z) {
        PyErr_NoMemory();
        return NULL;
    }
    for (Py_ssize_t k = 0; k < n_sec; k++) {
        PyObject *sec = PySequence_GetItem(orbit, k);
        PyObject *zk = PySequence_GetItem(zs, k);
        if (!sec || !zk) {
            Py_XDECREF(sec);
            Py_XDECREF(zk);
            return NULL;
        }
        self->z[k] = PyFloat_AsDouble(zk);
        Py_DECREF(zk);
        int bad = (self->z[k] == -1.0 && PyErr_Occurred())
                  || rows_into(sec, (long)rows, self->orbit + k * rows * NCOEF, "orbit rows");
        Py_DECREF(sec);
        if (bad)
            return NULL;
    }
    if (ramp_setup(&self->rin, rin, step_in) || ramp_setup(&self->rout, rout, step_out))
        return NULL;
    Py_INCREF(tracker);
    Py_XSETREF(self->tracker, (TrackerObject *)tracker);
    if (!self->nan_row && !(self->nan_row = floats_new(1, NULL, NHOT, NAN)))
        return NULL;
    Py_RETURN_NONE;
}

static inline void hot_eval(const double *r, double g, double gd, double gdd, double f,
                            double fd, double fdd, double *out)
{
    for (int m = 0; m < NHOT; m++) {
        const double *a = r + 6 * m;
        out[m] = g * a[0] + gd * a[1] + gdd * a[2] + f * a[3] + fd * a[4] + fdd * a[5];
    }
}

/* OrbitTable._blend */
static void blend(const PlayerObject *s, double z, int *k_out, double *b_out)
{
    const double *zs = s->z;
    int last = s->n_sec - 1;
    if (z <= zs[0]) {
        *k_out = 0;
        *b_out = 0.0;
        return;
    }
    if (z >= zs[last]) {
        *k_out = last - 1;
        *b_out = 1.0;
        return;
    }
    int k = 0;
    while (zs[k + 1] <= z)
        k++;
    double v = (z - zs[k]) / (zs[k + 1] - zs[k]);
    *k_out = k;
    *b_out = v * v * (3.0 - 2.0 * v);
}

/* OrbitTable.hot_at into out; 0 for a NaN row */
static int orbit_hot(const PlayerObject *s, double theta, double sigma, double z, double *out)
{
    double x = py_mod(theta, TWO_PI) * s->per_rad;
    if (x != x)
        return 0;
    long i = (long)x;
    double f = x - (double)i;
    double g = 1.0 - f;
    double d = sigma - 1.0;
    double gd = g * d;
    double fd = f * d;
    long stride = (s->n_theta + 1) * NCOEF;
    if (s->n_sec == 1) {
        hot_eval(s->orbit + i * NCOEF, g, gd, gd * d, f, fd, fd * d, out);
        return 1;
    }
    int k;
    double b;
    blend(s, z, &k, &b);
    hot_eval(s->orbit + k * stride + i * NCOEF, g, gd, gd * d, f, fd, fd * d, out);
    if (b == 0.0)
        return 1;
    double hi[NHOT];
    hot_eval(s->orbit + (k + 1) * stride + i * NCOEF, g, gd, gd * d, f, fd, fd * d, hi);
    double a = 1.0 - b;
    for (int m = 0; m < NHOT; m++)
        out[m] = a * out[m] + b * hi[m];
    return 1;
}

/* RampTable.hot_at into out; 0 for a NaN row */
/* RampTable._place: row i and fraction f of x = φ / step, held at the table's ends */
static void ramp_place(const Ramp *rp, double x, long *i_out, double *f_out)
{
    long last = rp->n - 1;
    if (x <= 0.0) {
        *i_out = 0;
        *f_out = 0.0;
    }
    else if (x >= (double)last) {
        *i_out = last;
        *f_out = 0.0;
    }
    else {
        *i_out = (long)x;
        *f_out = x - (double)*i_out;
    }
}

static int ramp_hot(const Ramp *rp, double phi, double sigma, double *out)
{
    double x = phi / rp->step;
    if (!(-INFINITY < x && x < INFINITY))
        return 0;
    long i;
    double f;
    ramp_place(rp, x, &i, &f);
    double g = 1.0 - f;
    double d = sigma - 1.0;
    double gd = g * d;
    double fd = f * d;
    hot_eval(rp->rows + i * NCOEF, g, gd, gd * d, f, fd, fd * d, out);
    return 1;
}

static PyObject *Player_at_cycle(PlayerObject *self, PyObject *arg)
{
    long long t;
    if (as_ll(arg, &t))
        return NULL;
    TrackerObject *tr = self->tracker;
    if (!tr) {
        PyErr_SetString(PyExc_RuntimeError, "at_cycle before _setup");
        return NULL;
    }
    double omega = tr->omega;
    double sigma = omega / self->omega0;
    if (!(fabs(sigma - 1.0) <= self->band_tol))
        Py_RETURN_NONE;
    double phi = tr->theta + omega * (double)(t - tr->map_ns - tr->t_ns) * 1e-9 - self->theta0;
    self->phi = phi;
    self->sigma = sigma;
    self->step_rad = omega * self->dt_s;
    double v[NHOT];
    int ok;
    if (phi >= self->phi_out) {
        self->phase = (phi - self->phi_out >= self->ramp_out_rad) ? DONE : RAMP_OUT;
        ok = ramp_hot(&self->rout, phi - self->phi_out, sigma, v);
    }
    else if (phi < self->phi_switch) {
        self->phase = RAMP_IN;
        ok = ramp_hot(&self->rin, phi, sigma, v);
    }
    else {
        self->phase = ORBIT;
        ok = orbit_hot(self, phi, sigma, self->feed * phi / TWO_PI, v);
    }
    PyObject *row;
    if (ok) {
        row = floats_new(1, v, NHOT, 0.0);
        if (!row)
            return NULL;
    }
    else {
        row = self->nan_row;
        Py_INCREF(row);
    }
    Py_INCREF(row);
    Py_XSETREF(self->row, row);
    return row;
}

/* Column 0 of the HOT coefficients (u_next) in OrbitTable.column_at's and RampTable.column_at's
 * form (Horner in d; not hot_eval's: the Python's two forms round differently) */
static inline double column_eval(const double *r, double f, double d)
{
    return (1.0 - f) * (r[0] + d * (r[1] + d * r[2])) + f * (r[3] + d * (r[4] + d * r[5]));
}

static double orbit_column(const PlayerObject *s, double theta, double d, double z)
{
    double x = py_mod(theta, TWO_PI) * s->per_rad;
    long i = (long)x;
    double f = x - (double)i;
    long stride = (s->n_theta + 1) * NCOEF;
    if (s->n_sec == 1)
        return column_eval(s->orbit + i * NCOEF, f, d);
    int k;
    double b;
    blend(s, z, &k, &b);
    double lo = column_eval(s->orbit + k * stride + i * NCOEF, f, d);
    double hi = column_eval(s->orbit + (k + 1) * stride + i * NCOEF, f, d);
    return (1.0 - b) * lo + b * hi;
}

static double ramp_column(const Ramp *rp, double phi, double d)
{
    long i;
    double f;
    ramp_place(rp, phi / rp->step, &i, &f);
    return column_eval(rp->rows + i * NCOEF, f, d);
}

/* PlayerCore.u_ahead_many and _u_next_at into v[0 .. n-1], n ≥ 1: u*_{j+i} for
 * i = 2 … n + 1; -1 with an exception set */
static int u_ahead_fill(PlayerObject *self, Py_ssize_t n, double *v)
{
    if (!self->tracker) {
        PyErr_SetString(PyExc_RuntimeError, "the look-ahead before _setup");
        return -1;
    }
    if (!self->row || !PyTuple_Check(self->row) || PyTuple_GET_SIZE(self->row) < NHOT) {
        PyErr_SetString(PyExc_IndexError, "the look-ahead before the cycle's row");
        return -1;
    }
    v[0] = PyFloat_AsDouble(PyTuple_GET_ITEM(self->row, 1));          /* u_next2 */
    if (v[0] == -1.0 && PyErr_Occurred())
        return -1;
    if (n == 1)
        return 0;
    double step = self->tracker->omega * self->dt_s, phi = self->phi, d = self->sigma - 1.0;
    double p_first = phi + 2.0 * step, p_last = phi + (double)n * step;
    double lo = p_last < p_first ? p_last : p_first;           /* Python's min and max */
    double hi = p_last > p_first ? p_last : p_first;
    int nan_all = !(-INFINITY < lo && hi < INFINITY);
    double out_at = self->phi_out, sw = self->phi_switch, feed = self->feed / TWO_PI;
    int where = nan_all ? -1 : (lo >= sw && hi < out_at) ? ORBIT : (lo >= out_at) ? RAMP_OUT
                                                                   : (hi < sw) ? RAMP_IN : DONE;
    for (Py_ssize_t i = 2; i <= n; i++) {
        double p = phi + (double)i * step;
        int at = where;
        if (at == DONE)                                         /* across a boundary */
            at = p < sw ? RAMP_IN : (p >= out_at ? RAMP_OUT : ORBIT);
        if (at == -1)
            v[i - 1] = NAN;
        else if (at == ORBIT)
            v[i - 1] = orbit_column(self, p, d, feed * p);
        else if (at == RAMP_OUT)
            v[i - 1] = ramp_column(&self->rout, p - out_at, d);
        else
            v[i - 1] = ramp_column(&self->rin, p, d);
    }
    return 0;
}

/* a buffer of n doubles: `local` when it holds them, else from the heap (free with
 * buffer_free) */
#define LOCAL_N 64
static double *buffer_for(Py_ssize_t n, double *local)
{
    if (n <= LOCAL_N)
        return local;
    double *v = PyMem_Malloc(sizeof(double) * (size_t)n);
    if (!v)
        PyErr_NoMemory();
    return v;
}

static void buffer_free(double *v, const double *local)
{
    if (v != local)
        PyMem_Free(v);
}

/* PlayerCore.u_ahead_many: u*_{j+i} for i = 2 … n + 1, a list */
static PyObject *Player_u_ahead_many(PlayerObject *self, PyObject *arg)
{
    Py_ssize_t n = PyLong_AsSsize_t(arg);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    if (n <= 0)
        return PyList_New(0);
    double local[LOCAL_N], *v = buffer_for(n, local);
    if (!v)
        return NULL;
    PyObject *out = u_ahead_fill(self, n, v) ? NULL : floats_new(0, v, n, 0.0);
    buffer_free(v, local);
    return out;
}

/* PlayerCore.currents_ahead(n, corrections, du, turns, limit_A): the look-ahead's current
 * setpoints, a tuple */
static PyObject *Player_currents_ahead(PlayerObject *self, PyObject *const *args,
                                       Py_ssize_t nargs)
{
    if (nargs != 5)
        return PyErr_Format(PyExc_TypeError,
                            "currents_ahead(n, corrections, du, turns, limit_A): %zd arguments",
                            nargs);
    Py_ssize_t n = PyLong_AsSsize_t(args[0]);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    double du = PyFloat_AsDouble(args[2]), turns = PyFloat_AsDouble(args[3]);
    double lim = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred())
        return NULL;
    if (n <= 0)
        return PyTuple_New(0);
    PyObject *corr = PySequence_Fast(args[1], "currents_ahead: corrections, a sequence");
    if (!corr)
        return NULL;
    PyObject *out = NULL;
    double local[LOCAL_N], *v = buffer_for(n, local);
    if (!v || u_ahead_fill(self, n, v))
        goto done;
    int learned = PySequence_Fast_GET_SIZE(corr) > n;
    PyObject **c = PySequence_Fast_ITEMS(corr);
    if (turns == 0.0) {
        PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
        goto done;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double a = v[i];
        if (learned) {
            double ci = PyFloat_AsDouble(c[i + 1]);
            if (ci == -1.0 && PyErr_Occurred())
                goto done;
            a = a + ci;
        }
        double x = (a + du) / turns;
        v[i] = x > lim ? lim : (x < -lim ? -lim : x);               /* NaN stays */
    }
    out = floats_new(1, v, n, 0.0);
done:
    if (v)
        buffer_free(v, local);
    Py_DECREF(corr);
    return out;
}

/* PlayerCore.learning_weight (Python's max(0.0, x) and min(1.0, x): NaN gives the bound) */
static PyObject *Player_learning_weight(PlayerObject *self, PyObject *unused)
{
    double w = 0.0, x;
    if (self->phase == ORBIT)
        w = 1.0;
    else if (self->phase == RAMP_OUT) {
        x = 1.0 - (self->phi - self->phi_out) / self->ramp_out_rad;
        if (x > w)
            w = x;
    }
    else if (self->phase == RAMP_IN) {
        x = 1.0 + (self->phi - self->phi_switch) / TWO_PI;
        if (x > w)
            w = x;
        if (!(w < 1.0))
            w = 1.0;
    }
    return PyFloat_FromDouble(w);
}

static PyObject *Player_orbit_hot(PlayerObject *self, PyObject *args)
{
    double theta, sigma, z = 0.0, v[NHOT];
    if (!PyArg_ParseTuple(args, "dd|d", &theta, &sigma, &z))
        return NULL;
    if (!self->orbit)
        return PyErr_Format(PyExc_RuntimeError, "orbit_hot before _setup");
    if (!orbit_hot(self, theta, sigma, z, v)) {
        Py_INCREF(self->nan_row);
        return self->nan_row;
    }
    return floats_new(1, v, NHOT, 0.0);
}

static PyObject *Player_ramp_hot(PlayerObject *self, PyObject *args)
{
    int which;
    double phi, sigma, v[NHOT];
    if (!PyArg_ParseTuple(args, "pdd", &which, &phi, &sigma))
        return NULL;
    const Ramp *rp = which ? &self->rout : &self->rin;
    if (!rp->rows)
        return PyErr_Format(PyExc_RuntimeError, "ramp_hot before _setup");
    if (!ramp_hot(rp, phi, sigma, v)) {
        Py_INCREF(self->nan_row);
        return self->nan_row;
    }
    return floats_new(1, v, NHOT, 0.0);
}

static int Player_traverse(PlayerObject *self, visitproc visit, void *arg)
{
    Py_VISIT(self->tracker);
    Py_VISIT(self->row);
    return 0;
}

static int Player_clear(PlayerObject *self)
{
    Py_CLEAR(self->tracker);
    Py_CLEAR(self->row);
    Py_CLEAR(self->nan_row);
    return 0;
}

static void Player_dealloc(PlayerObject *self)
{
    /* a Python subclass's dealloc releases its own type after this */
    PyTypeObject *tp = Py_TYPE(self);
    PyObject_GC_UnTrack(self);
    Player_clear(self);
    PyMem_Free(self->orbit);
    PyMem_Free(self->z);
    PyMem_Free(self->rin.rows);
    PyMem_Free(self->rout.rows);
    tp->tp_free((PyObject *)self);
}

static PyObject *Player_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    PlayerObject *self = (PlayerObject *)type->tp_alloc(type, 0);
    if (!self)
        return NULL;
    self->phi = self->sigma = self->step_rad = self->theta0 = NAN;
    self->phi_out = INFINITY;
    self->row = PyTuple_New(0);
    if (!self->row) {
        Py_DECREF(self);
        return NULL;
    }
    return (PyObject *)self;
}

static PyMethodDef Player_methods[] = {
    {"_setup", (PyCFunction)Player_setup, METH_VARARGS,
     "_setup(tracker, orbit_rows, section_z, per_rad, ramp_in_rows, ramp_in_step, "
     "ramp_out_rows, ramp_out_step, phi_switch, feed_m_per_rev, omega0, dt_s, band_tol, "
     "ramp_out_rad): the tables (`_hot_rows` entries) and constants"},
    {"at_cycle", (PyCFunction)Player_at_cycle, METH_O,
     "The `HOT` row of the cycle at t_ns, or None outside the band (AnglePlayback.at_cycle)"},
    {"u_ahead_many", (PyCFunction)Player_u_ahead_many, METH_O,
     "u*_{j+i} for i = 2 … n + 1, the look-ahead (PlayerCore.u_ahead_many)"},
    {"currents_ahead", (PyCFunction)(void (*)(void))Player_currents_ahead, METH_FASTCALL,
     "currents_ahead(n, corrections, du, turns, limit_A): the look-ahead's current setpoints "
     "(PlayerCore.currents_ahead)"},
    {"learning_weight", (PyCFunction)Player_learning_weight, METH_NOARGS,
     "The learned table's weight this cycle (PlayerCore.learning_weight)"},
    {"_orbit_hot", (PyCFunction)Player_orbit_hot, METH_VARARGS, "OrbitTable.hot_at"},
    {"_ramp_hot", (PyCFunction)Player_ramp_hot, METH_VARARGS,
     "_ramp_hot(out, phi, sigma): RampTable.hot_at of the ramp-out (out true) or ramp-in"},
    {NULL}};

static PyMemberDef Player_members[] = {
    {"phase", T_INT, offsetof(PlayerObject, phase), 0, "RAMP_IN, ORBIT, RAMP_OUT or DONE"},
    {"phi", T_DOUBLE, offsetof(PlayerObject, phi), 0, "the cycle's angle since the start"},
    {"sigma", T_DOUBLE, offsetof(PlayerObject, sigma), 0, "the speed ratio ω̂/ω0"},
    {"step_rad", T_DOUBLE, offsetof(PlayerObject, step_rad), 0, "ω̂ Δt (rad)"},
    {"theta0", T_DOUBLE, offsetof(PlayerObject, theta0), 0, "θ of the start index (rad)"},
    {"phi_out", T_DOUBLE, offsetof(PlayerObject, phi_out), 0, "where the ramp-out begins"},
    {"row", T_OBJECT_EX, offsetof(PlayerObject, row), 0, "the last cycle's HOT row"},
    {NULL}};

PyTypeObject rtctl_PlayerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "rtctl.runtime._anglecore.Player",
    .tp_doc = "The row of each RUNNING cycle (rtctl.runtime.angle_playback.PlayerCore).",
    .tp_basicsize = sizeof(PlayerObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = Player_new,
    .tp_dealloc = (destructor)Player_dealloc,
    .tp_traverse = (traverseproc)Player_traverse,
    .tp_clear = (inquiry)Player_clear,
    .tp_methods = Player_methods,
    .tp_members = Player_members,
};
