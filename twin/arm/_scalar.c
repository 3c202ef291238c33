/* The arm's kinematics' arithmetic, compiled: the planar chain with its partials, the tool
 * point, the 6 x 4 Jacobian, the closed-form IK's four branches (for one target, and for a
 * batch of targets), the numeric IK's damped least squares search, and its restarts'
 * critical tool pitches and scan over them. The planar two-link solution is written once
 * (two_link_core; the closed form's arm plane: wrist) and every closed form here uses it.
 * kinematics.py, ik.py and pitches.py check the inputs and build the results; this file is
 * only the arithmetic that CPython's per-operation cost made the whole time (a 5 us closed
 * form is ~150 float operations).
 *
 * Every expression is Python's own, in Python's order: IEEE doubles, libm's cos, sin, atan2
 * and sqrt (what the math module calls), `%` as Python's float remainder, and no fused
 * multiply-add (built with -ffp-contract=off). So the results are bit for bit those of the
 * same maths written in Python: tests/scalar_reference.py is that Python, this file's
 * specification, and tests/test_scalar.py compares every call the kinematics and the IKs
 * make with it, bit for bit (and the tool point and the Jacobian with numpy's batch
 * functions, which share no code with either).
 *
 * Lengths L1..L4 (m) come as the model's 4-tuple of floats, limits as 4-tuples (rad), joints
 * and points as floats (rad, m). Frames: the base frame; the planar chain is in the arm's
 * vertical plane (r from the j1 axis, z up), turned by q1 about z.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

static const double PI = 3.141592653589793;  /* math.pi */
static const double TWO_PI = 6.283185307179586;  /* 2.0 * math.pi */

/* Python's float `a % b` for b > 0 (Objects/floatobject.c, float_rem) */
static double py_mod(double a, double b) {
    double m = fmod(a, b);
    if (m != 0.0) {
        if ((b < 0.0) != (m < 0.0)) m += b;
    } else {
        m = copysign(0.0, b);
    }
    return m;
}

/* kinematics.wrap_angle: into [-pi, pi) */
static double wrap(double angle) { return py_mod(angle + PI, TWO_PI) - PI; }

/* A 4-tuple of floats (the model's lengths or limits) into v; 0 with an exception set if not */
static int four(PyObject *tuple, double v[4]) {
    if (!PyTuple_CheckExact(tuple) || PyTuple_GET_SIZE(tuple) != 4) {
        PyErr_SetString(PyExc_TypeError, "expected a tuple of 4 floats");
        return 0;
    }
    for (int k = 0; k < 4; k++) {
        v[k] = PyFloat_AsDouble(PyTuple_GET_ITEM(tuple, k));
        if (v[k] == -1.0 && PyErr_Occurred()) return 0;
    }
    return 1;
}

/* doubles from args[first..first+count) into v; 0 with an exception set if one is not a number */
static int floats(PyObject *const *args, Py_ssize_t first, Py_ssize_t count, double *v) {
    for (Py_ssize_t k = 0; k < count; k++) {
        v[k] = PyFloat_AsDouble(args[first + k]);
        if (v[k] == -1.0 && PyErr_Occurred()) return 0;
    }
    return 1;
}

/* n doubles from a list or tuple into v; 0 with an exception set if it is not one of n numbers */
static int sequence(PyObject *seq, Py_ssize_t n, double *v) {
    if (!(PyList_CheckExact(seq) || PyTuple_CheckExact(seq)) || PySequence_Fast_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_TypeError, "expected a list or tuple of %zd floats", n);
        return 0;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        v[k] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, k));
        if (v[k] == -1.0 && PyErr_Occurred()) return 0;
    }
    return 1;
}

static int arity(const char *name, Py_ssize_t got, Py_ssize_t want) {
    if (got == want) return 1;
    PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", name, want, got);
    return 0;
}

/* The planar chain at q2..q4: r, z (m) and dr/dq2..4, dz/dq2..4 (m/rad) into out[8] */
static void chain(const double L[4], double q2, double q3, double q4, double out[8]) {
    double t3 = q2 + q3;
    double t4 = t3 + q4;
    double c2 = cos(q2), s2 = sin(q2), c3 = cos(t3), s3 = sin(t3), c4 = cos(t4), s4 = sin(t4);
    double rz4 = L[3] * c4, zz4 = L[3] * s4;
    double rz3 = L[2] * c3 + rz4, zz3 = L[2] * s3 + zz4;
    double rz2 = L[1] * c2 + rz3, zz2 = L[1] * s2 + zz3;
    /* r = L1 + rz2, z = zz2; dr/dq_k = -zz_k, dz/dq_k = rz_k */
    out[0] = L[0] + rz2; out[1] = zz2;
    out[2] = -zz2; out[3] = -zz3; out[4] = -zz4;
    out[5] = rz2; out[6] = rz3; out[7] = rz4;
}

/* A new float64 array of the given shape holding v (row by row) */
static PyObject *array_of(const double *v, int ndim, npy_intp *shape) {
    PyObject *a = PyArray_SimpleNew(ndim, shape, NPY_DOUBLE);
    if (a == NULL) return NULL;
    memcpy(PyArray_DATA((PyArrayObject *)a), v, PyArray_NBYTES((PyArrayObject *)a));
    return a;
}

static PyObject *vector_of(const double *v, npy_intp n) { return array_of(v, 1, &n); }

/* The tool point in the arm's plane at q2..q4: r, z (m), summed from L1 outwards (the order
 * kinematics.tool_point's Python had; `chain` sums from the tool inwards for its partials) */
static void reach(const double L[4], double q2, double q3, double q4, double *r, double *z) {
    double t3 = q2 + q3;
    double t4 = t3 + q4;
    *r = L[0] + L[1] * cos(q2) + L[2] * cos(t3) + L[3] * cos(t4);
    *z = L[1] * sin(q2) + L[2] * sin(t3) + L[3] * sin(t4);
}

static PyObject *tuple_of(const double *v, Py_ssize_t n) {
    PyObject *t = PyTuple_New(n);
    if (t == NULL) return NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        PyObject *f = PyFloat_FromDouble(v[k]);
        if (f == NULL) { Py_DECREF(t); return NULL; }
        PyTuple_SET_ITEM(t, k, f);
    }
    return t;
}

PyDoc_STRVAR(planar_doc, "planar(lengths, q2, q3, q4) -> (r, z, dr/dq2, dr/dq3, dr/dq4, "
             "dz/dq2, dz/dq3, dz/dq4)\n\nThe tool point in the arm's plane (m) and its partials "
             "(m/rad).");

static PyObject *planar(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], q[3], out[8];
    if (!arity("planar", n, 4) || !four(args[0], L) || !floats(args, 1, 3, q)) return NULL;
    chain(L, q[0], q[1], q[2], out);
    return tuple_of(out, 8);
}

PyDoc_STRVAR(tool_point_doc, "tool_point(lengths, q1, q2, q3, q4) -> ndarray (3,)\n\n"
             "p_base_tool, m.");

static PyObject *tool_point(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], q[4];
    if (!arity("tool_point", n, 5) || !four(args[0], L) || !floats(args, 1, 4, q)) return NULL;
    double r, z;
    reach(L, q[1], q[2], q[3], &r, &z);
    double p[3] = {r * cos(q[0]), r * sin(q[0]), z};
    return vector_of(p, 3);
}

PyDoc_STRVAR(jacobian_doc, "jacobian(lengths, q1, q2, q3, q4) -> ndarray (6, 4)\n\n"
             "The geometric Jacobian in the base frame, rows v_x, v_y, v_z, w_x, w_y, w_z.");

static PyObject *jacobian(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], q[4], p[8];
    if (!arity("jacobian", n, 5) || !four(args[0], L) || !floats(args, 1, 4, q)) return NULL;
    chain(L, q[1], q[2], q[3], p);
    double r = p[0], c1 = cos(q[0]), s1 = sin(q[0]);
    /* the linear rows: the tool point's velocity; the angular rows: z0 = (0, 0, 1) for j1,
     * z1 = (sin q1, -cos q1, 0) for the pitch joints */
    double J[24] = {
        -s1 * r, c1 * p[2], c1 * p[3], c1 * p[4],
        c1 * r, s1 * p[2], s1 * p[3], s1 * p[4],
        0.0, p[5], p[6], p[7],
        0.0, s1, s1, s1,
        0.0, -c1, -c1, -c1,
        1.0, 0.0, 0.0, 0.0,
    };
    npy_intp shape[2] = {6, 4};
    return array_of(J, 2, shape);
}

/* A planar two-link chain (links near and far, m, both of some length) reaching a point at
 * squared distance d2 (m^2) from its base, written once for every closed form here: the
 * elbow's angle (rad, in [0, pi]: the far link's turn from the near one's line) and the turn
 * (rad, in [0, pi]) from the line to the point to the near link, for the elbow turned that
 * way (the other elbow is the mirror: both angles negated). Returns whether the point is
 * within reach (within 1e-12 of the cosine's range); beyond it, the chain stretched or folded
 * toward it. */
static int two_link_core(double d2, double near, double far, double *elbow, double *turn) {
    double c = (d2 - near * near - far * far) / (2.0 * near * far);
    int reached = !(c > 1.0 + 1e-12 || c < -1.0 - 1e-12);
    c = -1.0 < c ? c : -1.0;  /* min(1.0, max(-1.0, c)) */
    c = c < 1.0 ? c : 1.0;
    double s = sqrt(1.0 - c * c);
    *elbow = atan2(s, c);
    *turn = atan2(far * s, near + far * c);
    return reached;
}

/* The closed form's arm-plane part, written once (closed_form, scan, branches): for a target
 * at `radial` m from the shoulder's axis (signed: +-rho - L1, negative across the base) and
 * height z m, at tool pitch phi rad (cphi, sphi its cosine and sine), q2, q3, q4 (rad, q2 and
 * q4 wrapped into [-pi, pi)) of the elbow up (q[0]) and down (q[1]). Returns whether the
 * wrist is within reach (two_link_core); beyond it, the chain stretched or folded toward it. */
static int wrist(const double L[4], double radial, double z, double phi, double cphi,
                 double sphi, double q[2][3]) {
    double L2 = L[1], L3 = L[2], L4 = L[3];
    double rw = radial - L4 * cphi, zw = z - L4 * sphi;
    double elbow, turn;
    int reached = two_link_core(rw * rw + zw * zw, L2, L3, &elbow, &turn);
    double base = atan2(zw, rw);
    for (int down = 0; down < 2; down++) {
        /* elbow above the shoulder-wrist line <=> rw * sin(q3) < 0 */
        double sign = ((rw >= 0.0) == !down) ? -1.0 : 1.0;
        double q2 = py_mod(base - sign * turn + PI, TWO_PI) - PI, q3 = sign * elbow;
        q[down][0] = q2;
        q[down][1] = q3;
        q[down][2] = py_mod(phi - q2 - q3 + PI, TWO_PI) - PI;
    }
    return reached;
}

PyDoc_STRVAR(closed_form_doc,
    "closed_form(lengths, lower, upper, x, y, z, rho, phi, within_limits, rounding, names, "
    "near) -> (reachable, solutions, rejected)\n\n"
    "The closed form's four branches (base front/turned, elbow up/down, in the order of the "
    "names given) for the tool point (x, y, z) m at pitch phi rad, rho = hypot(x, y). "
    "solutions: IKSolution's fields (joints (4,) rad, residual m, name, distance rad) of each "
    "branch kept: with near (4 joints, rad), the joint distance from it, nearest first (ties "
    "in branch order), and near's yaw for a target on the j1 axis (rho <= 1e-12); with None, "
    "the solution's place in branch order (0.0, 1.0, ...) and yaw 0. With within_limits, a "
    "branch outside the limits by more than rounding rad is rejected (its name in rejected), "
    "one within rounding is clamped onto them. reachable: some branch reaches the target, "
    "limits aside.");

static PyObject *closed_form(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], lo[4], hi[4], v[5], e, near[4], distances[4];
    if (!arity("closed_form", n, 12) || !four(args[0], L) || !four(args[1], lo)
        || !four(args[2], hi) || !floats(args, 3, 5, v) || !floats(args, 9, 1, &e)) return NULL;
    int within_limits = PyObject_IsTrue(args[8]);
    if (within_limits < 0) return NULL;
    PyObject *names = args[10];
    if (!PyTuple_CheckExact(names) || PyTuple_GET_SIZE(names) != 4) {
        PyErr_SetString(PyExc_TypeError, "names must be a tuple of the 4 branches' names");
        return NULL;
    }
    int sort = args[11] != Py_None;
    if (sort && !four(args[11], near)) return NULL;
    double x = v[0], y = v[1], z = v[2], rho = v[3], phi = v[4];
    double yaw = rho > 1e-12 ? atan2(y, x) : sort ? near[0] : 0.0;
    double cphi = cos(phi), sphi = sin(phi);
    double L1 = L[0];
    PyObject *found = PyList_New(0), *rejected = PyList_New(0);
    if (found == NULL || rejected == NULL) goto fail;
    int reachable = 0;
    for (int turned = 0; turned < 2; turned++) {
        double q[2][3];
        if (!wrist(L, (turned ? -rho : rho) - L1, z, phi, cphi, sphi, q)) continue;
        reachable = 1;
        double yaw_branch = turned ? wrap(yaw + PI) : yaw;
        double c1 = cos(yaw_branch), s1 = sin(yaw_branch);
        for (int down = 0; down < 2; down++) {
            double q1 = yaw_branch, q2 = q[down][0], q3 = q[down][1], q4 = q[down][2];
            PyObject *name = PyTuple_GET_ITEM(names, 2 * turned + down);
            if (within_limits && !(lo[0] <= q1 && q1 <= hi[0] && lo[1] <= q2 && q2 <= hi[1]
                                   && lo[2] <= q3 && q3 <= hi[2] && lo[3] <= q4 && q4 <= hi[3])) {
                if (!(lo[0] - e <= q1 && q1 <= hi[0] + e && lo[1] - e <= q2 && q2 <= hi[1] + e
                      && lo[2] - e <= q3 && q3 <= hi[2] + e && lo[3] - e <= q4 && q4 <= hi[3] + e)) {
                    if (PyList_Append(rejected, name) < 0) goto fail;
                    continue;
                }
                /* round-off outside a limit: onto it */
                q1 = q1 < lo[0] ? lo[0] : q1 > hi[0] ? hi[0] : q1;
                q2 = q2 < lo[1] ? lo[1] : q2 > hi[1] ? hi[1] : q2;
                q3 = q3 < lo[2] ? lo[2] : q3 > hi[2] ? hi[2] : q3;
                q4 = q4 < lo[3] ? lo[3] : q4 > hi[3] ? hi[3] : q4;
            }
            /* residual: the forward kinematics of the solution, against the target */
            double rr, zz;
            reach(L, q2, q3, q4, &rr, &zz);
            double cq = c1, sq = s1;
            if (q1 != yaw_branch) { cq = cos(q1); sq = sin(q1); }
            double dx = rr * cq - x, dy = rr * sq - y, dz = zz - z;
            double qv[4] = {q1, q2, q3, q4};
            Py_ssize_t count = PyList_GET_SIZE(found), at = count;
            double distance = (double)count;
            if (sort) {
                double d1 = q1 - near[0], d2 = q2 - near[1], d3 = q3 - near[2], d4 = q4 - near[3];
                distance = sqrt(d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4);
                while (at > 0 && distances[at - 1] > distance) {  /* (stable: after equals) */
                    distances[at] = distances[at - 1];
                    at--;
                }
                distances[at] = distance;
            }
            PyObject *joints = vector_of(qv, 4);
            PyObject *item = joints == NULL ? NULL
                : Py_BuildValue("(NdOd)", joints, sqrt(dx * dx + dy * dy + dz * dz), name,
                                distance);
            if (item == NULL) goto fail;
            if (PyList_Insert(found, at, item) < 0) {
                Py_DECREF(item);
                goto fail;
            }
            Py_DECREF(item);
        }
    }
    return Py_BuildValue("(ONN)", reachable ? Py_True : Py_False, found, rejected);
fail:
    Py_XDECREF(found);
    Py_XDECREF(rejected);
    return NULL;
}

/* The numeric search's state at q: the task error, its squared norm, r, cos/sin q1 and the
 * planar partials */
typedef struct {
    double ex, ey, ez, ep, err2, r, c1, s1, a2, a3, a4, b2, b3, b4;
} State;

static void evaluate(const double L[4], const double target[3], int has_pitch, double phi,
                     double q1, double q2, double q3, double q4, State *s) {
    double p[8];
    chain(L, q2, q3, q4, p);
    s->r = p[0];
    s->a2 = p[2]; s->a3 = p[3]; s->a4 = p[4];
    s->b2 = p[5]; s->b3 = p[6]; s->b4 = p[7];
    s->c1 = cos(q1); s->s1 = sin(q1);
    s->ex = target[0] - s->r * s->c1;
    s->ey = target[1] - s->r * s->s1;
    s->ez = target[2] - p[1];
    s->ep = has_pitch ? py_mod(phi - q2 - q3 - q4 + PI, TWO_PI) - PI : 0.0;
    s->err2 = s->ex * s->ex + s->ey * s->ey + s->ez * s->ez + s->ep * s->ep;
}

/* dls's result: (q as an array, error, residual, iterations, converged) */
static PyObject *found(double q1, double q2, double q3, double q4, double error, double residual,
                       long iterations, int converged) {
    double q[4] = {q1, q2, q3, q4};
    PyObject *joints = vector_of(q, 4);
    if (joints == NULL) return NULL;
    return Py_BuildValue("(NddlO)", joints, error, residual, iterations,
                         converged ? Py_True : Py_False);
}

PyDoc_STRVAR(dls_doc,
    "dls(lengths, lower, upper, target, phi, q, tolerance, max_iterations, stall, mu, "
    "lambda_min) -> (q (4,) array, error, residual, iterations, converged)\n\n"
    "ik._dls's search from q (its docstring says what it does); phi None: position only.");

static PyObject *dls(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], lo[4], hi[4], t[3], q[4], phi = 0.0, tail[4];
    if (!arity("dls", n, 11) || !four(args[0], L) || !four(args[1], lo) || !four(args[2], hi)
        || !sequence(args[3], 3, t) || !sequence(args[5], 4, q) || !floats(args, 6, 1, tail)
        || !floats(args, 8, 3, tail + 1)) return NULL;
    int has_pitch = args[4] != Py_None;
    if (has_pitch && !floats(args, 4, 1, &phi)) return NULL;
    long max_iterations = PyLong_AsLong(args[7]);
    if (max_iterations == -1 && PyErr_Occurred()) return NULL;
    double tol2 = tail[0] * tail[0], stall = tail[1], mu = tail[2], lambda_min = tail[3];
    double q1 = q[0], q2 = q[1], q3 = q[2], q4 = q[3];
    State s, trial;
    evaluate(L, t, has_pitch, phi, q1, q2, q3, q4, &s);
    double stall2 = stall * stall, last2 = INFINITY;
    long iteration;  /* (the loop ends by a return or a break at max_iterations at the latest) */
    for (iteration = 0; iteration <= max_iterations; iteration++) {
        if (s.err2 < tol2) {
            return found(q1, q2, q3, q4, sqrt(s.err2), sqrt(s.err2 - s.ep * s.ep), iteration, 1);
        }
        if (iteration == max_iterations || (iteration >= 2 && s.err2 > stall2 * last2)) break;
        last2 = s.err2;
        double er = s.c1 * s.ex + s.s1 * s.ey, et = s.c1 * s.ey - s.s1 * s.ex;
        /* a_k = dr/dq_k (radial row), b_k = dz/dq_k (height row) */
        double lam = mu * s.err2 + lambda_min;
        double r = s.r;
        double d1 = r * et / (r * r + lam);
        if ((q1 <= lo[0] && d1 < 0) || (q1 >= hi[0] && d1 > 0)) d1 = 0.0;  /* held */
        /* active set: a pitch joint on a limit that the step pushes outwards is taken out of
         * the system (f_k = 0) and the others solve the task without it, in a second pass */
        double f2 = 1.0, f3 = 1.0, f4 = 1.0;
        double A2 = s.a2, A3 = s.a3, A4 = s.a4, B2 = s.b2, B3 = s.b3, B4 = s.b4;
        int on_limit = q2 <= lo[1] || q2 >= hi[1] || q3 <= lo[2] || q3 >= hi[2]
                       || q4 <= lo[3] || q4 >= hi[3];
        double d2 = 0.0, d3 = 0.0, d4 = 0.0;
        for (int pass = 0; pass < 2; pass++) {
            double Aaa = A2 * A2 + A3 * A3 + A4 * A4 + lam;
            double Abb = B2 * B2 + B3 * B3 + B4 * B4 + lam;
            double Aab = A2 * B2 + A3 * B3 + A4 * B4;
            if (!has_pitch) {
                double det = Aaa * Abb - Aab * Aab;
                double ya = (Abb * er - Aab * s.ez) / det, yb = (Aaa * s.ez - Aab * er) / det;
                d2 = A2 * ya + B2 * yb; d3 = A3 * ya + B3 * yb; d4 = A4 * ya + B4 * yb;
            } else {  /* symmetric 3x3 [[Aaa, Aab, Aac], [Aab, Abb, Abc], [Aac, Abc, Acc]] */
                double Aac = A2 + A3 + A4, Abc = B2 + B3 + B4, Acc = f2 + f3 + f4 + lam;
                double m11 = Abb * Acc - Abc * Abc, m12 = Aab * Acc - Abc * Aac;
                double m13 = Aab * Abc - Abb * Aac, m22 = Aaa * Acc - Aac * Aac;
                double m23 = Aaa * Abc - Aab * Aac, m33 = Aaa * Abb - Aab * Aab;
                double det = Aaa * m11 - Aab * m12 + Aac * m13;
                double ya = (m11 * er - m12 * s.ez + m13 * s.ep) / det;
                double yb = (-m12 * er + m22 * s.ez - m23 * s.ep) / det;
                double yc = (m13 * er - m23 * s.ez + m33 * s.ep) / det;
                d2 = A2 * ya + B2 * yb + yc * f2;
                d3 = A3 * ya + B3 * yb + yc * f3;
                d4 = A4 * ya + B4 * yb + yc * f4;
            }
            if (!on_limit) break;
            double g2 = (q2 <= lo[1] && d2 < 0) || (q2 >= hi[1] && d2 > 0) ? 0.0 : f2;
            double g3 = (q3 <= lo[2] && d3 < 0) || (q3 >= hi[2] && d3 > 0) ? 0.0 : f3;
            double g4 = (q4 <= lo[3] && d4 < 0) || (q4 >= hi[3] && d4 > 0) ? 0.0 : f4;
            if (g2 == f2 && g3 == f3 && g4 == f4) break;
            f2 = g2; f3 = g3; f4 = g4;
            A2 = s.a2 * f2; A3 = s.a3 * f3; A4 = s.a4 * f4;
            B2 = s.b2 * f2; B3 = s.b3 * f3; B4 = s.b4 * f4;
        }
        double step = 1.0, n1 = q1, n2 = q2, n3 = q3, n4 = q4;
        int fell = 0;
        for (int halving = 0; halving < 4; halving++) {  /* halve the step until the error falls */
            n1 = q1 + step * d1; n2 = q2 + step * d2; n3 = q3 + step * d3; n4 = q4 + step * d4;
            n1 = n1 < lo[0] ? lo[0] : n1 > hi[0] ? hi[0] : n1;
            n2 = n2 < lo[1] ? lo[1] : n2 > hi[1] ? hi[1] : n2;
            n3 = n3 < lo[2] ? lo[2] : n3 > hi[2] ? hi[2] : n3;
            n4 = n4 < lo[3] ? lo[3] : n4 > hi[3] ? hi[3] : n4;
            evaluate(L, t, has_pitch, phi, n1, n2, n3, n4, &trial);
            if (trial.err2 < s.err2) { fell = 1; break; }
            step *= 0.5;
        }
        if (!fell) {  /* stuck */
            return found(q1, q2, q3, q4, sqrt(s.err2), INFINITY, iteration, 0);
        }
        q1 = n1; q2 = n2; q3 = n3; q4 = n4; s = trial;
    }
    return found(q1, q2, q3, q4, sqrt(s.err2), INFINITY, iteration, 0);
}

/* Appends to out[*n] the far link's absolute angles (rad) of a planar two-link chain (link
 * lengths near, far, m) reaching the point at squared distance d2 (m^2) and `angle` (rad)
 * from its base, both elbows; nothing when the point is out of its reach (pitches._two_link) */
static void far_link_angles(double d2, double angle, double near, double far, double *out, int *n) {
    if (near * far == 0.0) {  /* one link of no length: the point at the other's length */
        if (fabs(sqrt(d2) - near - far) <= 1e-12) out[(*n)++] = angle;
        return;
    }
    double elbow, turn;
    if (!two_link_core(d2, near, far, &elbow, &turn)) return;
    out[(*n)++] = angle - turn + elbow;
    out[(*n)++] = angle + turn - elbow;
}

/* doubles from a list of at most max floats into v; the count, or -1 with an exception set */
static Py_ssize_t list_of(PyObject *list, Py_ssize_t max, double *v) {
    if (!PyList_CheckExact(list) || PyList_GET_SIZE(list) > max) {
        PyErr_Format(PyExc_TypeError, "expected a list of at most %zd floats", max);
        return -1;
    }
    Py_ssize_t n = PyList_GET_SIZE(list);
    for (Py_ssize_t k = 0; k < n; k++) {
        v[k] = PyFloat_AsDouble(PyList_GET_ITEM(list, k));
        if (v[k] == -1.0 && PyErr_Occurred()) return -1;
    }
    return n;
}

PyDoc_STRVAR(critical_doc,
    "critical(lengths, lower, upper, z, radial) -> list\n\n"
    "pitches.critical_pitches (its docstring says what they are): the tool pitches (rad, in "
    "[-pi, pi), sorted) where a pitch joint is at a limit or the wrist at full stretch or "
    "fold, for a target at height z (m) and radial coordinates `radial` (a list of one or two "
    "floats, m, from the shoulder), then the midpoint between each two neighbours.");

static PyObject *critical(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], lo[4], hi[4], z, radial[2], found[64];
    if (!arity("critical", n, 5) || !four(args[0], L) || !four(args[1], lo)
        || !four(args[2], hi) || !floats(args, 3, 1, &z)) return NULL;
    Py_ssize_t sides = list_of(args[4], 2, radial);
    if (sides < 0) return NULL;
    double L2 = L[1], L3 = L[2], L4 = L[3];
    int count = 0;
    for (Py_ssize_t k = 0; k < sides; k++) {
        double a = radial[k], d2 = a * a + z * z, angle = atan2(z, a);
        far_link_angles(d2, angle, L2 + L3, L4, found, &count);
        far_link_angles(d2, angle, fabs(L2 - L3), L4, found, &count);
        for (int h = 0; h < 2; h++) {  /* q3 held: links 2 and 3 one rigid link */
            double held = h ? hi[2] : lo[2];
            far_link_angles(d2, angle, hypot(L2 + L3 * cos(held), L3 * sin(held)), L4, found, &count);
        }
        for (int h = 0; h < 2; h++) {  /* q4 held: links 3 and 4 one, at mu to link 3 */
            double held = h ? hi[3] : lo[3];
            double mx = L3 + L4 * cos(held), mz = L4 * sin(held);
            int first = count;
            far_link_angles(d2, angle, L2, hypot(mx, mz), found, &count);
            double shift = held - atan2(mz, mx);
            for (int j = first; j < count; j++) found[j] = found[j] + shift;
        }
        for (int h = 0; h < 2; h++) {  /* q2 held: links 3 and 4 from the elbow */
            double held = h ? hi[1] : lo[1];
            double vx = a - L2 * cos(held), vz = z - L2 * sin(held);
            far_link_angles(vx * vx + vz * vz, atan2(vz, vx), L3, L4, found, &count);
        }
    }
    if (count == 0) return Py_BuildValue("[d]", 0.0);  /* nothing changes with the pitch */
    for (int j = 0; j < count; j++) found[j] = wrap(found[j]);
    for (int j = 1; j < count; j++) {  /* insertion sort: stable, as Python's */
        double v = found[j];
        int i = j;
        while (i > 0 && found[i - 1] > v) { found[i] = found[i - 1]; i--; }
        found[i] = v;
    }
    for (int j = 0; j < count; j++) {
        double next = j + 1 < count ? found[j + 1] : found[0] + TWO_PI;
        found[count + j] = (found[j] + next) / 2.0;
    }
    PyObject *list = PyList_New(2 * count);
    if (list == NULL) return NULL;
    for (int j = 0; j < 2 * count; j++) {
        PyObject *f = PyFloat_FromDouble(found[j]);
        if (f == NULL) { Py_DECREF(list); return NULL; }
        PyList_SET_ITEM(list, j, f);
    }
    return list;
}

PyDoc_STRVAR(scan_doc,
    "scan(lengths, lower, upper, z, yaws, radial, pitches, ref, preferred, rounding) -> "
    "(joints or None, violation)\n\n"
    "pitches.pitch_scan (its docstring says what it returns): every closed-form branch at "
    "each tool pitch (a list, rad) on the base sides given by their yaws and "
    "radial coordinates (lists of one or two floats, rad and m), for a target at height z "
    "(m); ref: 4 joints (rad), a list or tuple.");

/* a list of floats as a new PyMem array of doubles (*n of them); NULL with an exception set */
static double *doubles_of(PyObject *list, Py_ssize_t *n) {
    if (!PyList_CheckExact(list)) {
        PyErr_SetString(PyExc_TypeError, "expected a list of floats");
        return NULL;
    }
    *n = PyList_GET_SIZE(list);
    double *v = PyMem_Malloc((size_t)(*n > 0 ? *n : 1) * sizeof(double));
    if (v == NULL) return (double *)PyErr_NoMemory();
    for (Py_ssize_t k = 0; k < *n; k++) {
        v[k] = PyFloat_AsDouble(PyList_GET_ITEM(list, k));
        if (v[k] == -1.0 && PyErr_Occurred()) { PyMem_Free(v); return NULL; }
    }
    return v;
}

/* One branch at one pitch in scan: q2..q4 (rad), the worst limit excess (rad), whether the
 * target is reached and the branch within the limits */
typedef struct {
    double q[3], over;
    char reached, ok;
} Branch;

static PyObject *scan(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4], lo[4], hi[4], z, yaws[2], radial[2], ref[4], e;
    if (!arity("scan", n, 10) || !four(args[0], L) || !four(args[1], lo) || !four(args[2], hi)
        || !floats(args, 3, 1, &z) || !sequence(args[7], 4, ref) || !floats(args, 9, 1, &e))
        return NULL;
    Py_ssize_t sides = list_of(args[4], 2, yaws);
    if (sides < 0 || list_of(args[5], 2, radial) != sides) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "one radial per yaw");
        return NULL;
    }
    Py_ssize_t preferred = PyLong_AsSsize_t(args[8]);
    if (preferred == -1 && PyErr_Occurred()) return NULL;
    Py_ssize_t count;
    double *pitches = doubles_of(args[6], &count);
    if (pitches == NULL) return NULL;
    /* the branches, [side][elbow][pitch] */
    Branch *branches = PyMem_Malloc((size_t)(4 * (count > 0 ? count : 1)) * sizeof(Branch));
    if (branches == NULL) {
        PyMem_Free(pitches);
        return PyErr_NoMemory();
    }
#define AT(k, down, j) branches[((k) * 2 + (down)) * count + (j)]
    int any = 0;
    Py_ssize_t first_preferred = -1;
    for (Py_ssize_t k = 0; k < sides; k++) {
        for (Py_ssize_t j = 0; j < count; j++) {
            double phi = pitches[j];
            double q[2][3];
            char reached = (char)wrist(L, radial[k], z, phi, cos(phi), sin(phi), q);
            for (int down = 0; down < 2; down++) {
                Branch *b = &AT(k, down, j);
                memcpy(b->q, q[down], sizeof b->q);
                b->over = -INFINITY;
                for (int i = 0; i < 3; i++) {
                    double excess = fmax(lo[i + 1] - b->q[i], b->q[i] - hi[i + 1]);
                    b->over = excess > b->over ? excess : b->over;
                }
                b->reached = reached;
                b->ok = b->over <= e && reached;
                if (b->ok) {
                    any = 1;
                    if (j < preferred && (first_preferred < 0 || j < first_preferred))
                        first_preferred = j;
                }
            }
        }
    }
    PyObject *result;
    if (!any) {
        double least = INFINITY;
        for (Py_ssize_t i = 0; i < sides * 2 * count; i++) {
            if (branches[i].reached && branches[i].over < least) least = branches[i].over;
        }
        result = Py_BuildValue("(Od)", Py_None, least > 0.0 ? least : 0.0);
    } else {
        /* the nearest ref, at the first preferred pitch with a solution if there is one */
        Py_ssize_t last = first_preferred >= 0 ? first_preferred : count - 1;
        double best[4] = {0.0, 0.0, 0.0, 0.0}, best_d2 = INFINITY;
        for (Py_ssize_t k = 0; k < sides; k++) {
            for (int down = 0; down < 2; down++) {
                for (Py_ssize_t j = 0; j <= last; j++) {
                    Branch *b = &AT(k, down, j);
                    if (!b->ok) continue;
                    double c[4] = {yaws[k], b->q[0], b->q[1], b->q[2]}, d2 = 0.0;
                    for (int i = 0; i < 4; i++) {
                        c[i] = c[i] < lo[i] ? lo[i] : c[i] > hi[i] ? hi[i] : c[i];
                        d2 += (c[i] - ref[i]) * (c[i] - ref[i]);
                    }
                    if (d2 < best_d2) {  /* (the first of equals, as argmin) */
                        best_d2 = d2;
                        memcpy(best, c, sizeof best);
                    }
                }
            }
        }
        PyObject *joints = vector_of(best, 4);
        result = joints == NULL ? NULL : Py_BuildValue("(Nd)", joints, 0.0);
    }
#undef AT
    PyMem_Free(branches);
    PyMem_Free(pitches);
    return result;
}

PyDoc_STRVAR(branches_doc,
    "branches(lengths, x, y, z, phi, indices) -> (joints, reached)\n\n"
    "ik._branches (ik_closed_form_batch's arithmetic): the closed form's branches `indices` "
    "(a tuple of 1 to 4 indices into ik.BRANCHES, 2 * turned + down) for N targets at x, y, z "
    "(m) and tool pitch phi (rad), each a 1-D array of N floats, the limits not applied: "
    "joints a new (B, N, 4) float64 array (rad; j1 at atan2(y, x), turned: its opposite), "
    "reached a new (B, N) bool array (the wrist within reach: beyond it, the joints of the "
    "chain stretched or folded toward it).");

static PyObject *branches(PyObject *self, PyObject *const *args, Py_ssize_t n) {
    double L[4];
    if (!arity("branches", n, 6) || !four(args[0], L)) return NULL;
    PyObject *indices = args[5];
    Py_ssize_t count = PyTuple_CheckExact(indices) ? PyTuple_GET_SIZE(indices) : 0;
    if (count < 1 || count > 4) {
        PyErr_SetString(PyExc_TypeError, "indices must be a tuple of 1 to 4 branch indices");
        return NULL;
    }
    int which[4];
    for (Py_ssize_t b = 0; b < count; b++) {
        long index = PyLong_AsLong(PyTuple_GET_ITEM(indices, b));
        if (index == -1 && PyErr_Occurred()) return NULL;
        if (index < 0 || index > 3) {
            PyErr_SetString(PyExc_ValueError, "a branch index must be 0..3");
            return NULL;
        }
        which[b] = (int)index;
    }
    PyArrayObject *in[4] = {NULL, NULL, NULL, NULL};
    PyObject *joints = NULL, *reached = NULL;
    for (int k = 0; k < 4; k++) {
        in[k] = (PyArrayObject *)PyArray_FROMANY(args[1 + k], NPY_DOUBLE, 1, 1,
                                                 NPY_ARRAY_IN_ARRAY);
        if (in[k] == NULL) goto fail;
    }
    npy_intp N = PyArray_DIM(in[0], 0);
    for (int k = 1; k < 4; k++) {
        if (PyArray_DIM(in[k], 0) != N) {
            PyErr_SetString(PyExc_ValueError, "x, y, z and phi must have one length");
            goto fail;
        }
    }
    npy_intp qshape[3] = {count, N, 4}, rshape[2] = {count, N};
    joints = PyArray_SimpleNew(3, qshape, NPY_DOUBLE);
    reached = PyArray_SimpleNew(2, rshape, NPY_BOOL);
    if (joints == NULL || reached == NULL) goto fail;
    const double *x = PyArray_DATA(in[0]), *y = PyArray_DATA(in[1]), *z = PyArray_DATA(in[2]),
                 *phi = PyArray_DATA(in[3]);
    double *q = PyArray_DATA((PyArrayObject *)joints);
    npy_bool *r = PyArray_DATA((PyArrayObject *)reached);
    for (npy_intp i = 0; i < N; i++) {
        double rho = hypot(x[i], y[i]), yaw = atan2(y[i], x[i]);
        double cphi = cos(phi[i]), sphi = sin(phi[i]);
        double w[2][2][3];
        int within[2] = {-1, -1};  /* each side's wrist, solved when a branch needs it */
        for (Py_ssize_t b = 0; b < count; b++) {
            int turned = which[b] / 2, down = which[b] % 2;
            if (within[turned] < 0)
                within[turned] = wrist(L, (turned ? -rho : rho) - L[0], z[i], phi[i], cphi,
                                       sphi, w[turned]);
            double *out = q + (b * N + i) * 4;
            out[0] = turned ? wrap(yaw + PI) : yaw;
            memcpy(out + 1, w[turned][down], 3 * sizeof(double));
            r[b * N + i] = (npy_bool)within[turned];
        }
    }
    for (int k = 0; k < 4; k++) Py_DECREF(in[k]);
    return Py_BuildValue("(NN)", joints, reached);
fail:
    for (int k = 0; k < 4; k++) Py_XDECREF(in[k]);
    Py_XDECREF(joints);
    Py_XDECREF(reached);
    return NULL;
}

static PyMethodDef methods[] = {
    {"planar", (PyCFunction)(void (*)(void))planar, METH_FASTCALL, planar_doc},
    {"tool_point", (PyCFunction)(void (*)(void))tool_point, METH_FASTCALL, tool_point_doc},
    {"jacobian", (PyCFunction)(void (*)(void))jacobian, METH_FASTCALL, jacobian_doc},
    {"closed_form", (PyCFunction)(void (*)(void))closed_form, METH_FASTCALL, closed_form_doc},
    {"dls", (PyCFunction)(void (*)(void))dls, METH_FASTCALL, dls_doc},
    {"critical", (PyCFunction)(void (*)(void))critical, METH_FASTCALL, critical_doc},
    {"scan", (PyCFunction)(void (*)(void))scan, METH_FASTCALL, scan_doc},
    {"branches", (PyCFunction)(void (*)(void))branches, METH_FASTCALL, branches_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_scalar",
    .m_doc = "The arm's single-configuration kinematics, compiled (twin/arm/_scalar.c).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__scalar(void) {
    import_array();  /* numpy's C API (returns NULL with an ImportError set if it fails) */
    return PyModule_Create(&module);
}
