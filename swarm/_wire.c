/* The compiled form of swarm.messages._take_robot_states_py: an agent's batch of RobotStates,
 * taken while each is plain.
 *
 * It is the Python function's loop written again in C, in the same order: the payload's size,
 * header, finite floats and id range (robot_state_fields), its key among those already checked
 * (the set of (key, kind, id) triples _check_key keeps), "from the future", the sequence guard's
 * plain accepts (SequenceGuard._accept_plain: first number of a sender, or 1..window ahead of its
 * last), the receiver's own id, and the arrival estimate. It stops at the first state that is not
 * plain and returns its index, having changed nothing for it: the caller judges that one through
 * the checked path (which names the reject) and calls again for the rest.
 *
 * The guard's dictionaries are changed here under the guard's lock, which the caller holds; only
 * ints, floats and tuples are touched, so no Python code runs inside.
 *
 * Python is the reference: swarm.messages falls back on it when this module is not built and
 * when CGVF_CORE=python. tests/unit/test_wire_take.py holds the two together.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define STATE_SIZE 60 /* <2sBB I I d dd dd d */

static uint32_t le_u32(const unsigned char *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static double le_f64(const unsigned char *p) {
    uint64_t bits = 0;
    double value;
    int i;
    for (i = 7; i >= 0; i--) bits = (bits << 8) | p[i];
    memcpy(&value, &bits, sizeof value);
    return value;
}

/* 1: taken (or skipped as the receiver's own), 0: not plain (nothing changed), -1: error set. */
static int take_one(PyObject *sample, PyObject *seen, PyObject *kind, PyObject *last, PyObject *candidate,
                    unsigned long window, long own, double future, double t_receive, int has_after,
                    double arrived_after, PyObject *heard, PyObject *items, unsigned char version,
                    unsigned char type_code, unsigned long max_id) {
    PyObject *payload, *key, *id_obj = NULL, *seen_key = NULL, *seq_obj = NULL, *prior, *row = NULL;
    const unsigned char *p;
    uint32_t robot_id, seq;
    double t_send, w1, w2, r1, r2, bound, t_arrived, m;
    int found, result = -1;

    if (!PyTuple_Check(sample) || PyTuple_GET_SIZE(sample) != 2) return 0;
    payload = PyTuple_GET_ITEM(sample, 0);
    key = PyTuple_GET_ITEM(sample, 1);
    if (!PyUnicode_CheckExact(key)) return 0;
    if (PyBytes_CheckExact(payload) && PyBytes_GET_SIZE(payload) == STATE_SIZE)
        p = (const unsigned char *)PyBytes_AS_STRING(payload);
    else if (PyByteArray_CheckExact(payload) && PyByteArray_GET_SIZE(payload) == STATE_SIZE)
        p = (const unsigned char *)PyByteArray_AS_STRING(payload); /* read before any Python code runs */
    else
        return 0; /* anything else (a memoryview, a subclass) goes through the checked path */
    if (p[0] != 'C' || p[1] != 'G' || p[2] != version || p[3] != type_code) return 0;
    robot_id = le_u32(p + 4);
    seq = le_u32(p + 8);
    t_send = le_f64(p + 12);
    w1 = le_f64(p + 20);
    w2 = le_f64(p + 28);
    r1 = le_f64(p + 36);
    r2 = le_f64(p + 44);
    bound = le_f64(p + 52);
    if (robot_id > max_id) return 0;
    if (!(isfinite(t_send) && isfinite(w1) && isfinite(w2) && isfinite(r1) && isfinite(r2) && isfinite(bound)))
        return 0;
    id_obj = PyLong_FromUnsignedLong(robot_id);
    if (id_obj == NULL) return -1;
    seen_key = PyTuple_Pack(3, key, kind, id_obj);
    if (seen_key == NULL) goto done;
    found = PySet_Contains(seen, seen_key);
    if (found < 0) goto done;
    if (!found || t_send > future) {
        result = 0;
        goto done;
    }
    prior = PyDict_GetItemWithError(last, id_obj); /* borrowed */
    if (prior == NULL && PyErr_Occurred()) goto done;
    if (prior != NULL) {
        unsigned long before = PyLong_AsUnsignedLong(prior);
        uint32_t ahead;
        if (before == (unsigned long)-1 && PyErr_Occurred()) goto done;
        ahead = (uint32_t)(seq - (uint32_t)before); /* (seq - last) % 2**32 */
        if (!(ahead > 0 && ahead <= window)) {
            result = 0;
            goto done;
        }
    }
    seq_obj = PyLong_FromUnsignedLong(seq);
    if (seq_obj == NULL || PyDict_SetItem(last, id_obj, seq_obj) < 0) goto done;
    if (prior != NULL && PyDict_GET_SIZE(candidate) > 0) { /* _candidate.pop(sender, None) */
        found = PyDict_Contains(candidate, id_obj);
        if (found < 0 || (found && PyDict_DelItem(candidate, id_obj) < 0)) goto done;
    }
    if ((long)robot_id == own) {
        result = 1;
        goto done;
    }
    if (has_after) { /* min(max(t_send, arrived_after), t_receive), as Python picks */
        m = arrived_after > t_send ? arrived_after : t_send;
        t_arrived = t_receive < m ? t_receive : m;
    } else {
        t_arrived = t_receive;
    }
    row = Py_BuildValue("(Odd)", id_obj, t_arrived, t_send);
    if (row == NULL || PyList_Append(heard, row) < 0) goto done;
    Py_DECREF(row);
    row = Py_BuildValue("(Od(dd)d)", id_obj, t_send, w1, w2, bound);
    if (row == NULL || PyList_Append(items, row) < 0) goto done;
    result = 1;
done:
    Py_XDECREF(row);
    Py_XDECREF(seq_obj);
    Py_XDECREF(seen_key);
    Py_XDECREF(id_obj);
    return result;
}

PyDoc_STRVAR(take_doc,
             "take(samples, start, seen, kind, last, candidate, window, own, future, t_receive, arrived_after,\n"
             "     heard, items, version, type_code, max_id) -> int\n\n"
             "swarm.messages._take_robot_states_py's loop: the index of the first state not taken.");

static PyObject *take(PyObject *self, PyObject *args) {
    PyObject *samples, *seen, *kind, *last, *candidate, *after, *heard, *items, *fast;
    Py_ssize_t start, i, n;
    unsigned long window, max_id;
    long own;
    double future, t_receive, arrived_after = 0.0;
    unsigned char version, type_code;
    int has_after;

    if (!PyArg_ParseTuple(args, "OnO!UO!O!klddOO!O!bbk:take", &samples, &start, &PySet_Type, &seen, &kind,
                          &PyDict_Type, &last, &PyDict_Type, &candidate, &window, &own, &future, &t_receive,
                          &after, &PyList_Type, &heard, &PyList_Type, &items, &version, &type_code, &max_id))
        return NULL;
    has_after = after != Py_None;
    if (has_after) {
        arrived_after = PyFloat_AsDouble(after);
        if (arrived_after == -1.0 && PyErr_Occurred()) return NULL;
    }
    fast = PySequence_Fast(samples, "take: samples must be a sequence");
    if (fast == NULL) return NULL;
    n = PySequence_Fast_GET_SIZE(fast);
    i = start < 0 ? 0 : (start > n ? n : start);
    /* the size is read again each time and the sample held: a collection that runs a finalizer
     * while a row is built could change the list */
    for (; i < PySequence_Fast_GET_SIZE(fast); i++) {
        PyObject *sample = PySequence_Fast_GET_ITEM(fast, i);
        int r;
        Py_INCREF(sample);
        r = take_one(sample, seen, kind, last, candidate, window, own, future, t_receive, has_after,
                     arrived_after, heard, items, version, type_code, max_id);
        Py_DECREF(sample);
        if (r < 0) {
            Py_DECREF(fast);
            return NULL;
        }
        if (r == 0) break;
    }
    Py_DECREF(fast);
    return PyLong_FromSsize_t(i);
}

static PyMethodDef methods[] = {
    {"take", take, METH_VARARGS, take_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "swarm._wire",
    "The compiled form of swarm.messages._take_robot_states_py (swarm/_wire.c).", -1, methods,
};

PyMODINIT_FUNC PyInit__wire(void) { return PyModule_Create(&module_def); }
