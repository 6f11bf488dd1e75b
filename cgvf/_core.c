/* The compiled form of cgvf.networked.advance_one_floats: what every agent runs each tick.
 *
 * It is the Python function's loop written again in C, statement for statement and in the same
 * order of operations (built with -ffp-contract=off, so no multiply-add is fused): which
 * neighbours are relevant (_relevant_one), their balls (_ball_one), the believed pairs, the
 * constraints and the own Jacobian (believe), the law (law_at), the 2x2 implicit solve, the
 * safety filter (_filter_one) and the phi step. The surface is not here: it is evaluated by the
 * callable passed in (the surface's evaluate_one, or cgvf.surfaces.evaluate_point), so every
 * surface the Python path takes, this one takes. The only function whose last bit may differ is
 * hypot (the C library's, where Python has its own); tests/unit/test_networked_core.py holds the
 * two paths together over random states.
 *
 * Python is the reference: cgvf.networked falls back on it when this module is not built (no C
 * compiler where the package was installed), when a surface has more than MAX_N coordinates,
 * and when CGVF_CORE=python.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>

#define MAX_N 16

typedef struct {
    double ox, oy, t_sent, bound, bound_before, clock_error;
} Neighbour;

typedef struct {
    double ux, uy, eps, allowed;
} Constraint;

typedef struct {
    double ex, ey, dist;
} Pair;

typedef struct {
    int n;
    double sign, m_n1, m_n2, dx, dy, c, R, r, floor_, window, vmax, kappa, drift_speed;
    double k[MAX_N];
} Law;

typedef struct {
    double f[MAX_N], f1[MAX_N], f2[MAX_N];
    PyObject *obj; /* the callable's result: the law's point is returned as it came */
} Point;

typedef struct {
    double u[MAX_N], phi[MAX_N];
    double rate_x, rate_y, eta_x, eta_y, coordination_x, coordination_y;
} LawValue;

static double ball_one(double age, double bound, double bound_before, double error, double window,
                       double vmax, double drift_speed) {
    double early, late, worst, other;
    if (error == 0.0) { /* Python's `not error` */
        if (age >= 0.0) return age <= window ? bound * age : bound * window + vmax * (age - window);
        return bound_before * -age;
    }
    early = age - error;
    late = age + error;
    if (early >= 0.0)
        worst = early <= window ? bound * early : bound * window + vmax * (early - window);
    else
        worst = bound_before * -early;
    if (late >= 0.0)
        other = late <= window ? bound * late : bound * window + vmax * (late - window);
    else
        other = bound_before * -late;
    return (worst > other ? worst : other) + drift_speed * error;
}

/* _relevant_one: the indices of the neighbours kept, in order; returns how many. */
static Py_ssize_t relevant_one(const Neighbour *everyone, Py_ssize_t count, Py_ssize_t *keep, double wx,
                               double wy, double t0, double t1, double cap, const Law *law) {
    double span = t1 - t0, reach, near_limit, binding_limit, limit;
    Py_ssize_t i, kept = 0;
    if (0.0 > span) span = 0.0;
    reach = cap * span;
    near_limit = law->R + reach;
    binding_limit = 3.0 * cap / law->kappa + 2.0 * reach + reach + law->r;
    limit = near_limit > binding_limit ? near_limit : binding_limit;
    for (i = 0; i < count; i++) {
        const Neighbour *v = &everyone[i];
        double age = t0 - v->t_sent;
        double ex = wx - (v->ox + age * law->dx), ey = wy - (v->oy + age * law->dy);
        double s2 = ex * ex + ey * ey;
        double late = t1 - v->t_sent;
        double age_abs = age >= 0.0 ? age : -age, late_abs = late >= 0.0 ? late : -late;
        double oldest = (age_abs > late_abs ? age_abs : late_abs) + v->clock_error;
        double far = limit + (v->bound > v->bound_before ? v->bound : v->bound_before) * oldest +
                     law->drift_speed * v->clock_error;
        double s, unc0, unc1;
        if (oldest > law->window) far += law->vmax * (oldest - law->window);
        if (s2 >= far * far) continue;
        s = sqrt(s2);
        unc0 = ball_one(age, v->bound, v->bound_before, v->clock_error, law->window, law->vmax, law->drift_speed);
        unc1 = ball_one(late, v->bound, v->bound_before, v->clock_error, law->window, law->vmax, law->drift_speed);
        if (unc0 > unc1) unc1 = unc0;
        if (s < near_limit + unc1 || s - unc1 < binding_limit) keep[kept++] = i;
    }
    return kept;
}

typedef struct {
    Py_ssize_t pairs, constraints;
    double nearest, j11, j12, j22;
} Belief;

/* believe: the law's pairs, the nearest lower bound, the constraints and the own Jacobian. */
static Belief believe(double t, double wx, double wy, const Neighbour *everyone, const Py_ssize_t *heard,
                      Py_ssize_t count, const Law *law, Pair *pairs, Constraint *constraints) {
    Belief b = {0, 0, INFINITY, -law->c, 0.0, -law->c};
    const double R = law->R, r = law->r, window = law->window;
    Py_ssize_t i;
    for (i = 0; i < count; i++) {
        const Neighbour *v = heard == NULL ? &everyone[i] : &everyone[heard[i]];
        double age = t - v->t_sent;
        double px = v->ox + age * law->dx, py = v->oy + age * law->dy;
        double ex = wx - px, ey = wy - py;
        double dist = sqrt(ex * ex + ey * ey);
        double uncertainty = ball_one(age, v->bound, v->bound_before, v->clock_error, window, law->vmax,
                                      law->drift_speed);
        double lower = dist - uncertainty;
        double safe, ratio;
        Constraint *con = &constraints[b.constraints++];
        if (lower < b.nearest) b.nearest = lower;
        safe = dist > 1e-12 ? dist : 1e-12;
        ratio = uncertainty / safe;
        con->ux = ex / safe;
        con->uy = ey / safe;
        con->eps = ratio < 1.0 ? 2.0 * ratio : 2.0;
        con->allowed = law->kappa * (lower > r ? lower - r : 0.0);
        if (dist < R && -window <= age && age <= window) {
            double a, da, beta, dbeta_s;
            Pair *pair = &pairs[b.pairs++];
            if (dist < law->floor_) { /* the law is undefined at <= r: evaluate it just outside */
                double ux = 1.0, uy = 0.0;
                if (dist > 0) {
                    ux = ex / dist;
                    uy = ey / dist;
                }
                px = wx - ux * law->floor_;
                py = wy - uy * law->floor_;
                ex = wx - px;
                ey = wy - py;
                dist = sqrt(ex * ex + ey * ey);
            }
            pair->ex = ex;
            pair->ey = ey;
            pair->dist = dist;
            a = pow(dist - R, 2.0) / pow(dist - r, 2.0);
            da = 2.0 * (dist - R) * (R - r) / pow(dist - r, 3.0);
            beta = a / dist;
            dbeta_s = (da / dist - a / pow(dist, 2.0)) / dist;
            b.j11 += beta + dbeta_s * (ex * ex);
            b.j12 += dbeta_s * (ex * ey);
            b.j22 += beta + dbeta_s * (ey * ey);
        }
    }
    return b;
}

/* law_at: (desired_law) for this robot. */
static void law_at(double wx, double wy, double hx, double hy, const Point *point, const Pair *pairs,
                   Py_ssize_t count, const double *x_row, const Law *law, LawValue *out) {
    const int n = law->n;
    const double R = law->R, r = law->r;
    double k_phi[MAX_N], eta_x = 0.0, eta_y = 0.0, convergence_x = 0.0, convergence_y = 0.0;
    Py_ssize_t i;
    int j;
    for (j = 0; j < n; j++) {
        out->phi[j] = x_row[j] - point->f[j];
        k_phi[j] = law->k[j] * out->phi[j];
        out->u[j] = law->sign * (law->m_n2 * point->f1[j] - law->m_n1 * point->f2[j]) - k_phi[j];
    }
    for (i = 0; i < count; i++) { /* (de_eta): alpha(s)/s written out, as in ``repulsion`` */
        double dist = pairs[i].dist;
        double weight = pow(dist - R, 2.0) / (pow(dist - r, 2.0) * dist);
        eta_x += pairs[i].ex * weight;
        eta_y += pairs[i].ey * weight;
    }
    out->coordination_x = -law->c * (wx - hx) + eta_x;
    out->coordination_y = -law->c * (wy - hy) + eta_y;
    for (j = 0; j < n; j++) {
        convergence_x += k_phi[j] * point->f1[j];
        convergence_y += k_phi[j] * point->f2[j];
    }
    out->rate_x = law->dx + convergence_x + out->coordination_x;
    out->rate_y = law->dy + convergence_y + out->coordination_y;
    out->eta_x = eta_x;
    out->eta_y = eta_y;
}

/* _filter_one: the same passes and the same final scaling. */
static int filter_one(double *vx_io, double *vy_io, const Constraint *constraints, Py_ssize_t count,
                      double cap) {
    const int passes = 3;
    double vx = *vx_io, vy = *vy_io, speed = hypot(vx, vy), scale = 1.0;
    int limited = 0, pass;
    Py_ssize_t i;
    if (speed > cap) {
        vx = vx * cap / speed;
        vy = vy * cap / speed;
        speed = cap;
        limited = 1;
    }
    for (pass = 0; pass < passes; pass++) {
        double worst = 0.0, pick_x = 0.0, pick_y = 0.0;
        int picked = 0;
        for (i = 0; i < count; i++) {
            const Constraint *con = &constraints[i];
            double excess = -(vx * con->ux + vy * con->uy) + speed * con->eps - con->allowed;
            if (excess > worst) {
                worst = excess;
                pick_x = con->ux;
                pick_y = con->uy;
                picked = 1;
            }
        }
        if (!picked) {
            *vx_io = vx;
            *vy_io = vy;
            return limited;
        }
        vx = vx + worst * pick_x;
        vy = vy + worst * pick_y;
        speed = hypot(vx, vy);
        limited = 1;
    }
    for (i = 0; i < count; i++) {
        const Constraint *con = &constraints[i];
        double approach = -(vx * con->ux + vy * con->uy) + speed * con->eps;
        if (approach > con->allowed) {
            double allowed = con->allowed / approach;
            if (allowed < scale) scale = allowed;
        }
    }
    if (speed * scale > cap) {
        double most = cap / speed;
        if (most < scale) scale = most;
    }
    if (scale < 1.0) limited = 1;
    if (0.0 > scale) scale = 0.0;
    *vx_io = vx * scale;
    *vy_io = vy * scale;
    return limited;
}

/* n floats from a sequence of length n; 0 and an exception otherwise. */
static int floats_from(PyObject *seq, double *out, int n, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    Py_ssize_t i;
    if (fast == NULL) return 0;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: %zd values where the surface has n = %d", what,
                     PySequence_Fast_GET_SIZE(fast), n);
        Py_DECREF(fast);
        return 0;
    }
    for (i = 0; i < n; i++) {
        PyObject *item;
        if (i >= PySequence_Fast_GET_SIZE(fast)) { /* a list changed by an item's __float__ */
            PyErr_Format(PyExc_RuntimeError, "%s changed size while it was read", what);
            Py_DECREF(fast);
            return 0;
        }
        item = PySequence_Fast_GET_ITEM(fast, i);
        Py_INCREF(item);
        out[i] = PyFloat_AsDouble(item);
        Py_DECREF(item);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return 0;
        }
    }
    Py_DECREF(fast);
    return 1;
}

/* The surface at (w1, w2) through the callable: (f, F1, F2), each n floats. */
static int evaluate(PyObject *callable, double w1, double w2, int n, Point *point) {
    PyObject *args[2], *result, *fast;
    int ok;
    args[0] = PyFloat_FromDouble(w1);
    args[1] = PyFloat_FromDouble(w2);
    if (args[0] == NULL || args[1] == NULL) {
        Py_XDECREF(args[0]);
        Py_XDECREF(args[1]);
        return 0;
    }
    result = PyObject_Vectorcall(callable, args, 2, NULL);
    Py_DECREF(args[0]);
    Py_DECREF(args[1]);
    if (result == NULL) return 0;
    fast = PySequence_Fast(result, "the surface's point: (f, F1, F2)");
    if (fast == NULL) {
        Py_DECREF(result);
        return 0;
    }
    ok = PySequence_Fast_GET_SIZE(fast) == 3;
    if (!ok) PyErr_SetString(PyExc_ValueError, "the surface's point: (f, F1, F2) expected");
    ok = ok && floats_from(PySequence_Fast_GET_ITEM(fast, 0), point->f, n, "f") &&
         floats_from(PySequence_Fast_GET_ITEM(fast, 1), point->f1, n, "F1") &&
         floats_from(PySequence_Fast_GET_ITEM(fast, 2), point->f2, n, "F2");
    Py_DECREF(fast);
    if (!ok) {
        Py_DECREF(result);
        return 0;
    }
    Py_XSETREF(point->obj, result);
    return 1;
}

static PyObject *float_tuple(const double *values, int n) {
    PyObject *tuple = PyTuple_New(n);
    int j;
    if (tuple == NULL) return NULL;
    for (j = 0; j < n; j++) {
        PyObject *item = PyFloat_FromDouble(values[j]);
        if (item == NULL) {
            Py_DECREF(tuple);
            return NULL;
        }
        PyTuple_SET_ITEM(tuple, j, item);
    }
    return tuple;
}

/* The rows of ``list`` (count of them), read from a snapshot of it: nothing a row's conversion
 * does to the list can move what is read. */
static int read_neighbours(PyObject *list, Neighbour *out, Py_ssize_t count) {
    PyObject *rows = PyList_AsTuple(list);
    Py_ssize_t i;
    if (rows == NULL) return 0;
    if (PyTuple_GET_SIZE(rows) != count) {
        PyErr_SetString(PyExc_RuntimeError, "neighbours changed size while they were read");
        Py_DECREF(rows);
        return 0;
    }
    for (i = 0; i < count; i++) {
        double values[6];
        if (!floats_from(PyTuple_GET_ITEM(rows, i), values, 6,
                         "a neighbour: (w1, w2, t_sent, bound, bound_before, clock_error)")) {
            Py_DECREF(rows);
            return 0;
        }
        out[i].ox = values[0];
        out[i].oy = values[1];
        out[i].t_sent = values[2];
        out[i].bound = values[3];
        out[i].bound_before = values[4];
        out[i].clock_error = values[5];
    }
    Py_DECREF(rows);
    return 1;
}

static double arg_double(PyObject *const *args, Py_ssize_t i, int *ok) {
    double value = PyFloat_AsDouble(args[i]);
    if (value == -1.0 && PyErr_Occurred()) *ok = 0;
    return value;
}

#define N_ARGS 26

PyDoc_STRVAR(advance_doc,
             "advance(t0, t1, x_row, wx, wy, hat0x, hat0y, hat_rate_x, hat_rate_y, velocity, neighbours, "
             "evaluate, sign, m_n1, m_n2, k, c, R, r, floor, window, vmax, kappa, substep_s, cap, final_law)\n"
             "--\n\n"
             "cgvf.networked.advance_one_floats's loop once its arguments are floats; returns (x, (wx, wy), "
             "(u, (rate_x, rate_y), phi, (eta_x, eta_y), (coordination_x, coordination_y), point), min_seen, "
             "steps, limited): the fields of a StepFloats. Called by advance_one_floats only: see there.");

static PyObject *advance(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    Law law;
    double t0, t1, wx, wy, hat0x, hat0y, hat_rate_x, hat_rate_y, substep, cap, span, h, t, min_seen;
    double x_row[MAX_N], vel[MAX_N];
    PyObject *x_obj, *vel_obj, *neighbours_obj, *callable, *k_obj, *law_point = NULL, *result = NULL;
    Neighbour *everyone = NULL;
    Py_ssize_t *relevant = NULL, count, n_relevant, steps, step;
    Pair *pairs = NULL;
    Constraint *constraints = NULL;
    Point point, point_next;
    int have_point = 0, have_law = 0, final_law, limited = 0, ok = 1, n, j;
    LawValue value;
    (void)module;
    point.obj = point_next.obj = NULL;

    if (nargs != N_ARGS) {
        PyErr_Format(PyExc_TypeError, "advance() takes %d arguments (%zd given)", N_ARGS, nargs);
        return NULL;
    }
    t0 = arg_double(args, 0, &ok);
    t1 = arg_double(args, 1, &ok);
    x_obj = args[2];
    wx = arg_double(args, 3, &ok);
    wy = arg_double(args, 4, &ok);
    hat0x = arg_double(args, 5, &ok);
    hat0y = arg_double(args, 6, &ok);
    hat_rate_x = arg_double(args, 7, &ok);
    hat_rate_y = arg_double(args, 8, &ok);
    vel_obj = args[9];
    neighbours_obj = args[10];
    callable = args[11];
    law.sign = arg_double(args, 12, &ok);
    law.m_n1 = arg_double(args, 13, &ok);
    law.m_n2 = arg_double(args, 14, &ok);
    k_obj = args[15];
    law.c = arg_double(args, 16, &ok);
    law.R = arg_double(args, 17, &ok);
    law.r = arg_double(args, 18, &ok);
    law.floor_ = arg_double(args, 19, &ok);
    law.window = arg_double(args, 20, &ok);
    law.vmax = arg_double(args, 21, &ok);
    law.kappa = arg_double(args, 22, &ok);
    substep = arg_double(args, 23, &ok);
    cap = arg_double(args, 24, &ok);
    final_law = PyObject_IsTrue(args[25]);
    if (!ok || final_law < 0) return NULL;
    if (!PyList_Check(neighbours_obj)) {
        PyErr_SetString(PyExc_TypeError, "neighbours: a list of 6-tuples expected");
        return NULL;
    }
    n = (int)PySequence_Size(x_obj);
    if (n < 0) return NULL;
    if (n < 1 || n > MAX_N) {
        PyErr_Format(PyExc_ValueError, "x: %d coordinates, this core takes 1 to %d", n, MAX_N);
        return NULL;
    }
    law.n = n;
    if (!floats_from(x_obj, x_row, n, "x") || !floats_from(k_obj, law.k, n, "k")) return NULL;
    if (vel_obj != Py_None && !floats_from(vel_obj, vel, n, "x_velocity")) return NULL;
    law.dx = law.sign * law.m_n2;
    law.dy = -law.sign * law.m_n1;
    law.drift_speed = hypot(law.dx, law.dy);

    count = PyList_GET_SIZE(neighbours_obj);
    /* one block for the neighbours, the relevant indices, the pairs and the constraints */
    everyone = PyMem_Malloc((count ? count : 1) * sizeof(Neighbour));
    relevant = PyMem_Malloc((count ? count : 1) * sizeof(Py_ssize_t));
    pairs = PyMem_Malloc((count ? count : 1) * sizeof(Pair));
    constraints = PyMem_Malloc((count ? count : 1) * sizeof(Constraint));
    if (everyone == NULL || relevant == NULL || pairs == NULL || constraints == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    if (!read_neighbours(neighbours_obj, everyone, count)) goto done;

    span = t1 - t0;
    if (0.0 > span) span = 0.0;
    steps = (Py_ssize_t)ceil(span / substep - 1e-9);
    if (steps < 1) steps = 1;
    h = span / (double)steps;
    n_relevant = relevant_one(everyone, count, relevant, wx, wy, t0, t1, cap, &law);

    min_seen = INFINITY;
    t = t0;
    for (step = 0; step < (h > 0 ? steps : 0); step++) {
        Belief b = believe(t, wx, wy, everyone, relevant, n_relevant, &law, pairs, constraints);
        double gx, gy, a11, a12, a22, det, vx, vy, rel_x, rel_y, nx, ny;
        if (b.nearest < min_seen) min_seen = b.nearest;
        if (!have_point) {
            if (!evaluate(callable, wx, wy, n, &point)) goto done;
            have_point = 1;
        }
        law_at(wx, wy, hat0x + (t - t0) * hat_rate_x, hat0y + (t - t0) * hat_rate_y, &point, pairs, b.pairs,
               x_row, &law, &value);
        Py_XSETREF(law_point, Py_NewRef(point.obj));
        have_law = 1;
        gx = h * (value.rate_x - law.dx);
        gy = h * (value.rate_y - law.dy);
        /* linearly implicit Euler in the drift frame: (I - h J) dz = h g, solved by hand (2x2) */
        a11 = 1.0 - h * b.j11;
        a12 = -h * b.j12;
        a22 = 1.0 - h * b.j22;
        det = a11 * a22 - a12 * a12;
        if (det == 0.0) {
            PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
            goto done;
        }
        vx = (a22 * gx - a12 * gy) / det / h;
        vy = (a11 * gy - a12 * gx) / det / h;
        limited += filter_one(&vx, &vy, constraints, b.constraints, cap);
        rel_x = vx * h;
        rel_y = vy * h;
        nx = wx + h * law.dx + rel_x;
        ny = wy + h * law.dy + rel_y;
        if (vel_obj == Py_None) {
            /* the phi step of ``advance`` (exact decay, midpoint coupling), x = f(Omega) + phi */
            if (!evaluate(callable, nx, ny, n, &point_next)) goto done;
            for (j = 0; j < n; j++) {
                double decay = exp(-law.k[j] * h);
                double coupling = 0.5 * (point.f1[j] + point_next.f1[j]) * rel_x +
                                  0.5 * (point.f2[j] + point_next.f2[j]) * rel_y;
                if (law.k[j] * h == 0.0) {
                    PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
                    goto done;
                }
                x_row[j] = point_next.f[j] + (decay * value.phi[j] - coupling * (1 - decay) / (law.k[j] * h));
            }
            { /* point = point_next: swap, so that each keeps one reference */
                Point swap = point;
                point = point_next;
                point_next = swap;
            }
        } else {
            for (j = 0; j < n; j++) x_row[j] = x_row[j] + h * vel[j];
            have_point = 0;
        }
        wx = nx;
        wy = ny;
        t += h;
    }
    if (final_law || !have_law) {
        Belief b = believe(t1, wx, wy, everyone, NULL, count, &law, pairs, constraints);
        if (b.nearest < min_seen) min_seen = b.nearest;
        if (!have_point) {
            if (!evaluate(callable, wx, wy, n, &point)) goto done;
            have_point = 1;
        }
        law_at(wx, wy, hat0x + span * hat_rate_x, hat0y + span * hat_rate_y, &point, pairs, b.pairs, x_row, &law,
               &value);
        Py_XSETREF(law_point, Py_NewRef(point.obj));
    }
    {
        PyObject *x_out = float_tuple(x_row, n), *u = float_tuple(value.u, n), *phi = float_tuple(value.phi, n);
        if (x_out != NULL && u != NULL && phi != NULL) {
            result = Py_BuildValue("(N(dd)(N(dd)N(dd)(dd)O)dnn)", x_out, wx, wy, u, value.rate_x, value.rate_y,
                                   phi, value.eta_x, value.eta_y, value.coordination_x, value.coordination_y,
                                   law_point, min_seen, steps, (Py_ssize_t)limited);
        } else {
            Py_XDECREF(x_out);
            Py_XDECREF(u);
            Py_XDECREF(phi);
        }
    }
done:
    Py_XDECREF(law_point);
    Py_XDECREF(point.obj);
    Py_XDECREF(point_next.obj);
    PyMem_Free(everyone);
    PyMem_Free(relevant);
    PyMem_Free(pairs);
    PyMem_Free(constraints);
    return result;
}

PyDoc_STRVAR(relevant_doc,
             "relevant(neighbours, wx, wy, t0, t1, dx, dy, cap, window, vmax, kappa, R, r)\n"
             "--\n\n"
             "The indices of the neighbours advance keeps (cgvf.networked._relevant_one's), for the tests.");

static PyObject *relevant(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    Law law;
    double wx, wy, t0, t1, cap;
    Py_ssize_t count, kept, i, *keep = NULL;
    Neighbour *everyone = NULL;
    PyObject *result = NULL;
    int ok = 1;
    (void)module;
    if (nargs != 13 || !PyList_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "relevant() takes a list of neighbours and 12 floats");
        return NULL;
    }
    wx = arg_double(args, 1, &ok);
    wy = arg_double(args, 2, &ok);
    t0 = arg_double(args, 3, &ok);
    t1 = arg_double(args, 4, &ok);
    law.dx = arg_double(args, 5, &ok);
    law.dy = arg_double(args, 6, &ok);
    cap = arg_double(args, 7, &ok);
    law.window = arg_double(args, 8, &ok);
    law.vmax = arg_double(args, 9, &ok);
    law.kappa = arg_double(args, 10, &ok);
    law.R = arg_double(args, 11, &ok);
    law.r = arg_double(args, 12, &ok);
    if (!ok) return NULL;
    law.drift_speed = hypot(law.dx, law.dy);
    count = PyList_GET_SIZE(args[0]);
    everyone = PyMem_Malloc((count ? count : 1) * sizeof(Neighbour));
    keep = PyMem_Malloc((count ? count : 1) * sizeof(Py_ssize_t));
    if (everyone == NULL || keep == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    if (!read_neighbours(args[0], everyone, count)) goto done;
    kept = relevant_one(everyone, count, keep, wx, wy, t0, t1, cap, &law);
    result = PyList_New(kept);
    for (i = 0; result != NULL && i < kept; i++) {
        PyObject *index = PyLong_FromSsize_t(keep[i]);
        if (index == NULL) Py_CLEAR(result);
        else PyList_SET_ITEM(result, i, index);
    }
done:
    PyMem_Free(everyone);
    PyMem_Free(keep);
    return result;
}

static PyMethodDef methods[] = {
    {"advance", (PyCFunction)(void (*)(void))advance, METH_FASTCALL, advance_doc},
    {"relevant", (PyCFunction)(void (*)(void))relevant, METH_FASTCALL, relevant_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "cgvf._core",
    "The compiled float path of cgvf.networked.advance_one (see cgvf/_core.c).", -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__core(void) {
    PyObject *module = PyModule_Create(&module_def);
    if (module != NULL && PyModule_AddIntConstant(module, "MAX_N", MAX_N) < 0) {
        Py_DECREF(module);
        return NULL;
    }
    return module;
}
