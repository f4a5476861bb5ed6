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
 *   offsets(counts, most) -> list(accumulate(counts, initial=0)), or the index of the first count
 *       over most
 *   vector(data, code, finite, max_abs, lo, hi) -> a column's little-endian float64 / int64 / bool
 *       bytes as a list of Python values (as numpy's frombuffer(...).tolist()), or None where a
 *       value fails its check (the caller then finds and words it)
 *   strs_ok(values, most) -> every value is a str of at most `most` characters (False: the caller
 *       checks them one by one and words the error)
 *   pack(values, code) -> the little-endian float64 / int64 / bool bytes of a list whose every value
 *       is exactly a float / int / bool (as numpy's array(values, dtype).tobytes()), or None where
 *       one is not (the caller sends a plain list); OverflowError for an int past int64, as numpy
 * Any exception (a failed __post_init__ included) propagates as it is.
 *
 * Build: setuptools compiles it as an optional extension (schemas/setup.py, which records this
 * file's SHA-256 in the module as SOURCE_SHA256); without a C compiler the package still installs
 * and decodes in pure Python.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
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
            if (i >= PyList_GET_SIZE(cols[j])) {  /* only if a __post_init__ shrank a column */
                PyErr_SetString(PyExc_RuntimeError, "a column changed while its objects were built");
                goto fail;
            }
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
        /* rows after the first start as a copy of the first (the same keys, in the same order, in a
           table of the same size: no resizing) and have their values replaced */
        PyObject *d = i ? PyDict_Copy(PyList_GET_ITEM(out, 0)) : PyDict_New();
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

static PyObject *offsets(PyObject *self, PyObject *args) {
    PyObject *lens;
    Py_ssize_t most;
    if (!PyArg_ParseTuple(args, "O!n", &PyList_Type, &lens, &most)) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(lens);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyList_GET_ITEM(lens, i);
        if (!PyLong_CheckExact(v)) { PyErr_SetString(PyExc_TypeError, "counts must be ints"); return NULL; }
        int overflow;
        long long c = PyLong_AsLongLongAndOverflow(v, &overflow);
        if (c == -1 && PyErr_Occurred()) return NULL;
        if (overflow > 0 || c > (long long)most) return PyLong_FromSsize_t(i);
        if (overflow < 0 || c < 0) { PyErr_SetString(PyExc_ValueError, "counts must not be negative"); return NULL; }
    }
    PyObject *out = PyList_New(n + 1);
    if (!out) return NULL;
    Py_ssize_t total = 0;
    PyObject *z = PyLong_FromSsize_t(0);
    if (!z) { Py_DECREF(out); return NULL; }
    PyList_SET_ITEM(out, 0, z);
    for (Py_ssize_t i = 0; i < n; i++) {
        total += PyLong_AsSsize_t(PyList_GET_ITEM(lens, i));  /* each <= most: no overflow for any real table */
        PyObject *t = PyLong_FromSsize_t(total);
        if (!t) { Py_DECREF(out); return NULL; }
        PyList_SET_ITEM(out, i + 1, t);
    }
    return out;
}

/* vector(data, code, finite, max_abs, lo, hi): the values of little-endian bytes `data` ('f': float64,
   'i': int64, '?': bool bytes) as a list of Python floats / ints / bools, or None where a value fails
   its check (a non-finite float when `finite`, |v| > max_abs or NaN when max_abs is not None, an int
   outside [lo, hi] for bounds that are not None, a bool byte other than 0 / 1): the caller then
   finds and words it. */
static PyObject *vector(PyObject *self, PyObject *args) {
    Py_buffer buf;
    int code, finite;
    PyObject *max_obj, *lo_obj, *hi_obj;
    if (!PyArg_ParseTuple(args, "y*CpOOO", &buf, &code, &finite, &max_obj, &lo_obj, &hi_obj)) return NULL;
    const unsigned char *p = buf.buf;
    Py_ssize_t size = code == '?' ? 1 : 8;
    PyObject *out = NULL;
    if ((code != 'f' && code != 'i' && code != '?') || buf.len % size) {
        PyErr_SetString(PyExc_ValueError, "code must be 'f', 'i' or '?' and the data whole items");
        goto done;
    }
    Py_ssize_t n = buf.len / size;
    int has_max = max_obj != Py_None, has_lo = lo_obj != Py_None, has_hi = hi_obj != Py_None;
    double max_abs = has_max ? PyFloat_AsDouble(max_obj) : 0.0;
    long long lo = has_lo ? PyLong_AsLongLong(lo_obj) : 0, hi = has_hi ? PyLong_AsLongLong(hi_obj) : 0;
    if (PyErr_Occurred()) goto done;
    out = PyList_New(n);
    if (!out) goto done;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v;
        if (code == 'f') {
            double x = PyFloat_Unpack8((const char *)p + 8 * i, 1);
            if (x == -1.0 && PyErr_Occurred()) { Py_CLEAR(out); goto done; }
            if ((finite && !isfinite(x)) || (has_max && !(fabs(x) <= max_abs))) { Py_CLEAR(out); out = Py_NewRef(Py_None); goto done; }
            v = PyFloat_FromDouble(x);
        } else if (code == 'i') {
            unsigned long long u = 0;
            for (int b = 7; b >= 0; b--) u = (u << 8) | p[8 * i + b];
            long long x = (long long)u;
            if ((has_lo && x < lo) || (has_hi && x > hi)) { Py_CLEAR(out); out = Py_NewRef(Py_None); goto done; }
            v = PyLong_FromLongLong(x);
        } else {
            if (p[i] > 1) { Py_CLEAR(out); out = Py_NewRef(Py_None); goto done; }
            v = Py_NewRef(p[i] ? Py_True : Py_False);
        }
        if (!v) { Py_CLEAR(out); goto done; }
        PyList_SET_ITEM(out, i, v);
    }
done:
    PyBuffer_Release(&buf);
    return out;
}

static PyObject *strs_ok(PyObject *self, PyObject *args) {
    PyObject *values;
    Py_ssize_t most;
    if (!PyArg_ParseTuple(args, "O!n", &PyList_Type, &values, &most)) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(values);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyList_GET_ITEM(values, i);
        if (!PyUnicode_CheckExact(v) || PyUnicode_GET_LENGTH(v) > most) Py_RETURN_FALSE;
    }
    Py_RETURN_TRUE;
}

/* pack(values, code): encoding's counterpart of vector: one pass that checks each value's exact type
   ('f': float, 'i': int, not bool, '?': bool) and writes it little-endian; None where a value has
   another type. */
static PyObject *pack(PyObject *self, PyObject *args) {
    PyObject *values;
    int code;
    if (!PyArg_ParseTuple(args, "O!C", &PyList_Type, &values, &code)) return NULL;
    if (code != 'f' && code != 'i' && code != '?') {
        PyErr_SetString(PyExc_ValueError, "code must be 'f', 'i' or '?'");
        return NULL;
    }
    Py_ssize_t n = PyList_GET_SIZE(values), size = code == '?' ? 1 : 8;
    PyObject *out = PyBytes_FromStringAndSize(NULL, n * size);
    if (!out) return NULL;
    unsigned char *p = (unsigned char *)PyBytes_AS_STRING(out);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyList_GET_ITEM(values, i);
        if (code == 'f') {
            if (!PyFloat_CheckExact(v)) goto other;
            if (PyFloat_Pack8(PyFloat_AS_DOUBLE(v), (char *)p + 8 * i, 1) < 0) goto fail;
        } else if (code == 'i') {
            if (!PyLong_CheckExact(v)) goto other;
            int overflow = 0;
            long long x = PyLong_AsLongLongAndOverflow(v, &overflow);
            if (overflow) {
                PyErr_SetString(PyExc_OverflowError, "Python int too large to convert to C long");
                goto fail;
            }
            if (x == -1 && PyErr_Occurred()) goto fail;
            unsigned long long u = (unsigned long long)x;
            for (int b = 0; b < 8; b++, u >>= 8) p[8 * i + b] = (unsigned char)(u & 0xFF);
        } else {
            if (!PyBool_Check(v)) goto other;
            p[i] = v == Py_True;
        }
    }
    return out;
other:
    Py_DECREF(out);
    Py_RETURN_NONE;
fail:
    Py_DECREF(out);
    return NULL;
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
    {"offsets", offsets, METH_VARARGS,
     "offsets(counts, most) -> [0, c0, c0 + c1, ...], or the index of the first count over most"},
    {"vector", vector, METH_VARARGS,
     "vector(data, code, finite, max_abs, lo, hi) -> the little-endian values as a list, or None where one fails"},
    {"strs_ok", strs_ok, METH_VARARGS, "strs_ok(values, most) -> every value a str of at most most characters"},
    {"pack", pack, METH_VARARGS,
     "pack(values, code) -> the values as little-endian bytes, or None where one has another type"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_columns", "C builder of the column tables' objects",
                                       -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__columns(void) {
    EMPTY_TUPLE = PyTuple_New(0);
    POST_INIT = PyUnicode_InternFromString("__post_init__");
    if (!EMPTY_TUPLE || !POST_INIT) return NULL;
    PyObject *m = PyModule_Create(&moduledef);
    if (!m) return NULL;
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", NSL_COLUMNS_SOURCE_SHA256) < 0) { Py_DECREF(m); return NULL; }
    return m;
}
