/*
 * Optional C builder of the column tables' objects (nsl_schemas.codec, docs/DESIGN.md#messages).
 *
 * `decode` checks a table's columns first (numpy, or one pass over a list's types); what is left
 * is building the Python objects: one dataclass per row, a list or dict per row of a list / dict
 * column. These loops do that with the same results as the Python code they replace, which stays
 * the reference and the fallback when this module is not built:
 *   objects(cls, names, columns, post_init) -> [cls(**{names[j]: columns[j][i]}) for every row i]
 *       as the dataclass __init__ does it: object.__new__(cls), one attribute store per field in
 *       field order, then __post_init__() when the class has one (codec uses it only for plain
 *       dataclasses whose __init__ is the generated one, see codec._plain_dataclass)
 *   split(flat, offsets, as_tuple) -> [flat[a:b] for a, b in pairwise(offsets)] (lists or tuples)
 *   uniform_dicts(names, values, rows) -> [dict(zip(names, values[i*w:(i+1)*w])) for every row i]
 *   keyed_dicts(keys, values, offsets) -> [dict(zip(keys[a:b], values[a:b])) for each a, b]
 * Any exception (a failed __post_init__ included) propagates as it is.
 *
 * Build: setuptools compiles it as an optional extension (schemas/setup.py, which records this
 * file's SHA-256 in the module as SOURCE_SHA256); without a C compiler the package still installs
 * and decodes in pure Python.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#ifndef NSL_COLUMNS_SOURCE_SHA256
#define NSL_COLUMNS_SOURCE_SHA256 ""  /* setup.py passes the SHA-256 of this file */
#endif

static PyObject *EMPTY_TUPLE = NULL;
static PyObject *POST_INIT = NULL;  /* "__post_init__" */

/* offsets: a list of ints, non-decreasing, from 0 to at most n (ValueError otherwise) */
static Py_ssize_t *read_offsets(PyObject *offsets, Py_ssize_t n, Py_ssize_t *count) {
    if (!PyList_Check(offsets)) { PyErr_SetString(PyExc_TypeError, "offsets must be a list"); return NULL; }
    Py_ssize_t m = PyList_GET_SIZE(offsets);
    Py_ssize_t *out = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(m ? m : 1));
    if (!out) { PyErr_NoMemory(); return NULL; }
    Py_ssize_t prev = 0;
    for (Py_ssize_t i = 0; i < m; i++) {
        Py_ssize_t v = PyLong_AsSsize_t(PyList_GET_ITEM(offsets, i));
        if (v == -1 && PyErr_Occurred()) { PyMem_Free(out); return NULL; }
        if (v < prev || v > n || (i == 0 && v != 0)) {
            PyMem_Free(out);
            PyErr_SetString(PyExc_ValueError, "offsets must rise from 0 to at most the items' count");
            return NULL;
        }
        out[i] = prev = v;
    }
    *count = m;
    return out;
}

static PyObject *objects(PyObject *self, PyObject *args) {
    PyTypeObject *cls;
    PyObject *names, *columns;
    int post_init;
    if (!PyArg_ParseTuple(args, "O!O!O!p", &PyType_Type, &cls, &PyTuple_Type, &names, &PyList_Type, &columns,
                          &post_init))
        return NULL;
    Py_ssize_t k = PyTuple_GET_SIZE(names);
    if (PyList_GET_SIZE(columns) != k) {
        PyErr_SetString(PyExc_ValueError, "one column per name");
        return NULL;
    }
    if (!k) {
        PyErr_SetString(PyExc_ValueError, "at least one column");
        return NULL;
    }
    PyObject **cols = PyMem_Malloc(sizeof(PyObject *) * (size_t)k);
    if (!cols) return PyErr_NoMemory();
    Py_ssize_t rows = -1;
    for (Py_ssize_t j = 0; j < k; j++) {
        PyObject *c = PyList_GET_ITEM(columns, j);
        if (!PyList_Check(c)) {
            PyMem_Free(cols);
            PyErr_SetString(PyExc_TypeError, "columns must be lists");
            return NULL;
        }
        if (rows >= 0 && PyList_GET_SIZE(c) != rows) {
            PyMem_Free(cols);
            PyErr_SetString(PyExc_ValueError, "columns differ in length");
            return NULL;
        }
        rows = PyList_GET_SIZE(c);
        cols[j] = c;
    }
    PyObject *out = PyList_New(rows);
    if (!out) { PyMem_Free(cols); return NULL; }
    for (Py_ssize_t i = 0; i < rows; i++) {
        PyObject *obj = cls->tp_new(cls, EMPTY_TUPLE, NULL);
        if (!obj) goto fail;
        PyList_SET_ITEM(out, i, obj);
        for (Py_ssize_t j = 0; j < k; j++) {
            if (PyObject_SetAttr(obj, PyTuple_GET_ITEM(names, j), PyList_GET_ITEM(cols[j], i)) < 0) goto fail;
        }
        if (post_init) {
            PyObject *r = PyObject_CallMethodNoArgs(obj, POST_INIT);
            if (!r) goto fail;
            Py_DECREF(r);
        }
    }
    PyMem_Free(cols);
    return out;
fail:
    PyMem_Free(cols);
    Py_DECREF(out);  /* rows not reached are NULL: list dealloc skips them */
    return NULL;
}

static PyObject *split(PyObject *self, PyObject *args) {
    PyObject *flat, *offsets;
    int as_tuple;
    if (!PyArg_ParseTuple(args, "O!Op", &PyList_Type, &flat, &offsets, &as_tuple)) return NULL;
    Py_ssize_t m;
    Py_ssize_t *offs = read_offsets(offsets, PyList_GET_SIZE(flat), &m);
    if (!offs) return NULL;
    Py_ssize_t rows = m ? m - 1 : 0;
    PyObject *out = PyList_New(rows);
    if (!out) { PyMem_Free(offs); return NULL; }
    PyObject **items = ((PyListObject *)flat)->ob_item;
    for (Py_ssize_t i = 0; i < rows; i++) {
        Py_ssize_t a = offs[i], n = offs[i + 1] - a;
        PyObject *part = as_tuple ? PyTuple_New(n) : PyList_New(n);
        if (!part) { PyMem_Free(offs); Py_DECREF(out); return NULL; }
        for (Py_ssize_t t = 0; t < n; t++) {
            PyObject *v = items[a + t];
            Py_INCREF(v);
            if (as_tuple) PyTuple_SET_ITEM(part, t, v); else PyList_SET_ITEM(part, t, v);
        }
        PyList_SET_ITEM(out, i, part);
    }
    PyMem_Free(offs);
    return out;
}

static PyObject *uniform_dicts(PyObject *self, PyObject *args) {
    PyObject *names, *values;
    Py_ssize_t rows;
    if (!PyArg_ParseTuple(args, "O!O!n", &PyList_Type, &names, &PyList_Type, &values, &rows)) return NULL;
    Py_ssize_t w = PyList_GET_SIZE(names);
    if (rows < 0 || (w ? PyList_GET_SIZE(values) / w != rows || PyList_GET_SIZE(values) % w : PyList_GET_SIZE(values))) {
        PyErr_SetString(PyExc_ValueError, "values must hold rows * len(names) items");
        return NULL;
    }
    PyObject *out = PyList_New(rows);
    if (!out) return NULL;
    for (Py_ssize_t i = 0; i < rows; i++) {
        PyObject *d = PyDict_New();
        if (!d) { Py_DECREF(out); return NULL; }
        PyList_SET_ITEM(out, i, d);
        for (Py_ssize_t j = 0; j < w; j++) {
            if (PyDict_SetItem(d, PyList_GET_ITEM(names, j), PyList_GET_ITEM(values, i * w + j)) < 0) {
                Py_DECREF(out);
                return NULL;
            }
        }
    }
    return out;
}

static PyObject *keyed_dicts(PyObject *self, PyObject *args) {
    PyObject *keys, *values, *offsets;
    if (!PyArg_ParseTuple(args, "O!O!O", &PyList_Type, &keys, &PyList_Type, &values, &offsets)) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(keys);
    if (PyList_GET_SIZE(values) != n) {
        PyErr_SetString(PyExc_ValueError, "one value per key");
        return NULL;
    }
    Py_ssize_t m;
    Py_ssize_t *offs = read_offsets(offsets, n, &m);
    if (!offs) return NULL;
    Py_ssize_t rows = m ? m - 1 : 0;
    PyObject *out = PyList_New(rows);
    if (!out) { PyMem_Free(offs); return NULL; }
    for (Py_ssize_t i = 0; i < rows; i++) {
        PyObject *d = PyDict_New();
        if (!d) goto fail;
        PyList_SET_ITEM(out, i, d);
        for (Py_ssize_t t = offs[i]; t < offs[i + 1]; t++) {
            if (PyDict_SetItem(d, PyList_GET_ITEM(keys, t), PyList_GET_ITEM(values, t)) < 0) goto fail;
        }
    }
    PyMem_Free(offs);
    return out;
fail:
    PyMem_Free(offs);
    Py_DECREF(out);
    return NULL;
}

static PyMethodDef methods[] = {
    {"objects", objects, METH_VARARGS, "objects(cls, names, columns, post_init) -> one cls object per row"},
    {"split", split, METH_VARARGS, "split(flat, offsets, as_tuple) -> [flat[a:b] for a, b in pairwise(offsets)]"},
    {"uniform_dicts", uniform_dicts, METH_VARARGS,
     "uniform_dicts(names, values, rows) -> [dict(zip(names, row's values)) for every row]"},
    {"keyed_dicts", keyed_dicts, METH_VARARGS,
     "keyed_dicts(keys, values, offsets) -> [dict(zip(keys[a:b], values[a:b])) for a, b in pairwise(offsets)]"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_columns", "C builder of the column tables' objects",
                                       -1, methods};

PyMODINIT_FUNC PyInit__columns(void) {
    EMPTY_TUPLE = PyTuple_New(0);
    POST_INIT = PyUnicode_InternFromString("__post_init__");
    if (!EMPTY_TUPLE || !POST_INIT) return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (!m) return NULL;
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", NSL_COLUMNS_SOURCE_SHA256) < 0) { Py_DECREF(m); return NULL; }
    return m;
}
