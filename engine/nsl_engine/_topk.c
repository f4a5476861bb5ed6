/*
 * Optional C accelerator for the topkproofs provenance (nsl_engine.provenance).
 *
 * It works on the Python representation: a tag is a tuple of clauses, a clause is
 * (prob: float, pos, neg, groups, chain) with pos / neg / groups sets of ints (frozensets from the
 * Python code; the clauses built here hold IdSets, `ids`, one sorted array each, equal to and
 * hashing as the frozenset), and it implements the same operations with the same results,
 * orderings and tie-breaking as the Python code it replaces (which stays the reference and the
 * fallback when this module is not built):
 * merge / mult / add / add_many_rules / with_rule / negate (cnf2dnf_k with Rust's BinaryHeap
 * order) / minus / recover (weighted model count, the same floating-point operations in the same
 * order as provenance.wmc, so bit-identical). Beyond the algebra it runs the two hot loops that
 * buy a real share of a frame (docs/RESULTS.md, "What the C accelerator buys"): ingest + run_rule
 * (input facts to tags, and the join loop runtime._codegen generates for a rule of a non-recursive
 * stratum) and proofs (top-k clauses -> the caller's proof / fact message objects, the loop of
 * nsl_reasoner.bridge._ProofBuilder.proofs).
 *
 * Build: setuptools compiles it as an optional extension (setup.py, which records this file's
 * SHA-256 in the module as SOURCE_SHA256); without a C compiler the package still installs and
 * uses the pure-Python code.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#ifndef NSL_TOPK_SOURCE_SHA256
#define NSL_TOPK_SOURCE_SHA256 ""  /* setup.py passes the SHA-256 of this file */
#endif
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

static PyObject *EMPTY = NULL;        /* the empty IdSet (ids()), for the clauses built here */
static PyObject *EMPTY_TUPLE = NULL;  /* () */
static PyTypeObject *CERTAIN = NULL;  /* provenance.Certain */
static double TIE_RTOL = 1e-9;

/* ------------------------------------------------------------------ small helpers */

static inline double fact_prob(PyObject *probs, Py_ssize_t f) {
    return PyFloat_AS_DOUBLE(PyList_GET_ITEM(probs, f));
}

static inline long fact_group(PyObject *groups, Py_ssize_t f) {
    return PyLong_AsLong(PyList_GET_ITEM(groups, f));
}

static int cmp_ssize(const void *a, const void *b) {
    Py_ssize_t x = *(const Py_ssize_t *)a, y = *(const Py_ssize_t *)b;
    return (x > y) - (x < y);
}

/* ascending sort of a short array of ints (insertion sort; qsort for long ones) */
static void sort_codes(Py_ssize_t *a, Py_ssize_t n) {
    if (n > 24) { qsort(a, (size_t)n, sizeof(Py_ssize_t), cmp_ssize); return; }
    for (Py_ssize_t i = 1; i < n; i++) {
        Py_ssize_t x = a[i], j = i - 1;
        while (j >= 0 && a[j] > x) { a[j + 1] = a[j]; j--; }
        a[j + 1] = x;
    }
}

/* Fact and group ids as int objects, shared across calls (ints are immutable, so sharing is invisible;
 * it saves allocating and freeing one int per id handed to Python). */
#define INT_CACHE_MAX (1 << 17)
static PyObject **int_cache = NULL;
static Py_ssize_t int_cache_n = 0;

static PyObject *cached_int(Py_ssize_t v) {
    if (v < 0 || v >= INT_CACHE_MAX) return PyLong_FromSsize_t(v);
    if (v >= int_cache_n) {
        Py_ssize_t ncap = int_cache_n ? int_cache_n : 1024;
        while (ncap <= v) ncap *= 2;
        PyObject **nc = PyMem_Realloc(int_cache, sizeof(PyObject *) * (size_t)ncap);
        if (!nc) { PyErr_NoMemory(); return NULL; }
        memset(nc + int_cache_n, 0, sizeof(PyObject *) * (size_t)(ncap - int_cache_n));
        int_cache = nc;
        int_cache_n = ncap;
    }
    PyObject *o = int_cache[v];
    if (!o) {
        o = PyLong_FromSsize_t(v);
        if (!o) return NULL;
        int_cache[v] = o;
    }
    Py_INCREF(o);
    return o;
}

/* ------------------------------------------------------------------ IdSet: the clause sets built here
 *
 * The pos / neg / groups sets of the clauses this module builds are IdSets: an immutable set of
 * non-negative ints stored as one sorted array in one object (no hash table, not tracked by the GC).
 * To Python an IdSet is a frozenset of the same ints: equal to it (both ways), the same hash,
 * len / in / iteration (ascending) / | & - / isdisjoint, so tags built here compare equal to the
 * pure-Python reference's and its code can take them as inputs. Inputs may be either: the
 * operations here read a frozenset's ids into a sorted array (View) and an IdSet's in place.
 */
typedef struct {
    PyObject_VAR_HEAD      /* ob_size: number of ids */
    Py_hash_t hash;        /* -1 until computed */
    Py_ssize_t ids[1];     /* ob_size ids, ascending, distinct, >= 0 */
} IdSet;

static PyTypeObject IdSetType;
static PyObject *EMPTY_IDS = NULL;  /* the empty IdSet */
static int HASH_COMPATIBLE = 0;     /* init checked that ids_hash equals frozenset's hash */

#define IS_IDS(o) (Py_TYPE(o) == &IdSetType)
#define IDS_N(o) Py_SIZE(o)
#define IDS_V(o) (((IdSet *)(o))->ids)

/* size of a clause set (IdSet or frozenset) */
static inline Py_ssize_t SZ(PyObject *s) { return IS_IDS(s) ? IDS_N(s) : PySet_GET_SIZE(s); }

/* a new IdSet of ids[0..n), which must be ascending and distinct */
static PyObject *ids_new(const Py_ssize_t *ids, Py_ssize_t n) {
    if (n == 0 && EMPTY_IDS) { Py_INCREF(EMPTY_IDS); return EMPTY_IDS; }
    IdSet *s = PyObject_NewVar(IdSet, &IdSetType, n);
    if (!s) return NULL;
    s->hash = -1;
    if (n) memcpy(s->ids, ids, sizeof(Py_ssize_t) * (size_t)n);
    return (PyObject *)s;
}

/* ascending, distinct copy of ids[0..n) (sorted in place) as an IdSet */
static PyObject *ids_from(Py_ssize_t *ids, Py_ssize_t n) {
    sort_codes(ids, n);
    Py_ssize_t m = 0;
    for (Py_ssize_t i = 0; i < n; i++) if (!m || ids[m - 1] != ids[i]) ids[m++] = ids[i];
    return ids_new(ids, m);
}

/* The sorted ids of a clause set: an IdSet's own array, or a frozenset's ints copied and sorted. */
typedef struct { const Py_ssize_t *v; Py_ssize_t n; Py_ssize_t *heap; Py_ssize_t buf[16]; } View;

static int view(View *w, PyObject *s) {
    w->heap = NULL;
    if (IS_IDS(s)) { w->v = IDS_V(s); w->n = IDS_N(s); return 0; }
    if (!PyAnySet_Check(s)) { PyErr_SetString(PyExc_TypeError, "clause sets must be frozensets of ints"); return -1; }
    Py_ssize_t n = PySet_GET_SIZE(s), m = 0, pos = 0;
    Py_ssize_t *out = w->buf;
    if (n > 16) {
        out = w->heap = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)n);
        if (!out) { PyErr_NoMemory(); return -1; }
    }
    PyObject *key;
    Py_hash_t hash;
    while (_PySet_NextEntry(s, &pos, &key, &hash) && m < n) {
        Py_ssize_t v = PyLong_Check(key) ? PyLong_AsSsize_t(key) : -1;
        if (v < 0) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "clause sets must hold non-negative ints");
            PyMem_Free(w->heap); w->heap = NULL;
            return -1;
        }
        out[m++] = v;
    }
    sort_codes(out, m);
    w->v = out; w->n = m;
    return 0;
}

static inline void view_done(View *w) { if (w->heap) { PyMem_Free(w->heap); w->heap = NULL; } }

/* whether two sorted arrays share an element */
static int meets(const Py_ssize_t *a, Py_ssize_t na, const Py_ssize_t *b, Py_ssize_t nb) {
    Py_ssize_t i = 0, j = 0;
    while (i < na && j < nb) {
        if (a[i] < b[j]) i++;
        else if (b[j] < a[i]) j++;
        else return 1;
    }
    return 0;
}

/* sorted union of two sorted id arrays into out (room for na + nb); returns its length, *common = they meet */
static Py_ssize_t union_sorted(const Py_ssize_t *a, Py_ssize_t na, const Py_ssize_t *b, Py_ssize_t nb,
                               Py_ssize_t *out, int *common) {
    Py_ssize_t i = 0, j = 0, m = 0;
    while (i < na && j < nb) {
        if (a[i] < b[j]) out[m++] = a[i++];
        else if (b[j] < a[i]) out[m++] = b[j++];
        else { out[m++] = a[i]; i++; j++; *common = 1; }
    }
    while (i < na) out[m++] = a[i++];
    while (j < nb) out[m++] = b[j++];
    return m;
}

/* frozenset's hash of the same ints (CPython's frozenset_hash: xor of shuffled element hashes, then
 * the size and a final dispersion; a non-negative int below 2**61 - 1 hashes to itself) */
static inline Py_uhash_t shuffle_bits(Py_uhash_t h) { return ((h ^ 89869747UL) ^ (h << 16)) * 3644798167UL; }

static Py_hash_t ids_hash_of(const Py_ssize_t *v, Py_ssize_t n) {
    Py_uhash_t hash = 0;
    for (Py_ssize_t i = 0; i < n; i++) hash ^= shuffle_bits((Py_uhash_t)v[i]);
    hash ^= ((Py_uhash_t)n + 1) * 1927868237UL;
    hash ^= (hash >> 11) ^ (hash >> 25);
    hash = hash * 69069U + 907133923UL;
    if (hash == (Py_uhash_t)-1) hash = 590923713UL;
    return (Py_hash_t)hash;
}

static PyObject *ids_tuple(PyObject *s) {
    PyObject *t = PyTuple_New(IDS_N(s));
    if (!t) return NULL;
    for (Py_ssize_t i = 0; i < IDS_N(s); i++) {
        PyObject *v = cached_int(IDS_V(s)[i]);
        if (!v) { Py_DECREF(t); return NULL; }
        PyTuple_SET_ITEM(t, i, v);
    }
    return t;
}

static PyObject *ids_frozenset(PyObject *s) {
    PyObject *t = ids_tuple(s);
    if (!t) return NULL;
    PyObject *f = PyFrozenSet_New(t);
    Py_DECREF(t);
    return f;
}

static Py_hash_t ids_hash(PyObject *s) {
    IdSet *x = (IdSet *)s;
    if (x->hash != -1) return x->hash;
    Py_hash_t h;
    if (HASH_COMPATIBLE && (IDS_N(s) == 0 || IDS_V(s)[IDS_N(s) - 1] < ((Py_ssize_t)1 << 60))) {
        h = ids_hash_of(IDS_V(s), IDS_N(s));
    } else {
        PyObject *f = ids_frozenset(s);
        if (!f) return -1;
        h = PyObject_Hash(f);
        Py_DECREF(f);
        if (h == -1) return -1;
    }
    x->hash = h;
    return h;
}

static Py_ssize_t ids_len(PyObject *s) { return IDS_N(s); }

static int ids_contains(PyObject *s, PyObject *key) {
    if (!PyLong_Check(key)) {
        /* as in the frozenset (1.0 is in it when 1 is) */
        PyObject *f = ids_frozenset(s);
        if (!f) return -1;
        int r = PySet_Contains(f, key);
        Py_DECREF(f);
        return r;
    }
    int overflow = 0;
    long long v = PyLong_AsLongLongAndOverflow(key, &overflow);
    if (v == -1 && PyErr_Occurred()) return -1;
    if (overflow || v < 0) return 0;
    Py_ssize_t lo = 0, hi = IDS_N(s);
    const Py_ssize_t *a = IDS_V(s);
    while (lo < hi) { Py_ssize_t mid = (lo + hi) / 2; if (a[mid] < v) lo = mid + 1; else hi = mid; }
    return lo < IDS_N(s) && a[lo] == v;
}

static PyObject *ids_iter(PyObject *s) {
    PyObject *t = ids_tuple(s);
    if (!t) return NULL;
    PyObject *it = PyObject_GetIter(t);
    Py_DECREF(t);
    return it;
}

static PyObject *ids_richcompare(PyObject *a, PyObject *b, int op) {
    if (op != Py_EQ && op != Py_NE) Py_RETURN_NOTIMPLEMENTED;
    PyObject *s = IS_IDS(a) ? a : b, *o = s == a ? b : a;
    int eq;
    if (IS_IDS(o)) {
        eq = IDS_N(s) == IDS_N(o) && memcmp(IDS_V(s), IDS_V(o), sizeof(Py_ssize_t) * (size_t)IDS_N(s)) == 0;
    } else if (PyAnySet_Check(o)) {
        if (PySet_GET_SIZE(o) != IDS_N(s)) eq = 0;
        else {
            eq = 1;
            for (Py_ssize_t i = 0; i < IDS_N(s) && eq; i++) {
                PyObject *v = cached_int(IDS_V(s)[i]);
                if (!v) return NULL;
                int c = PySet_Contains(o, v);
                Py_DECREF(v);
                if (c < 0) return NULL;
                eq = c;
            }
        }
    } else {
        Py_RETURN_NOTIMPLEMENTED;
    }
    if (op == Py_NE) eq = !eq;
    return PyBool_FromLong(eq);
}

/* a | b, a & b, a - b: an IdSet when both are IdSets, else the frozenset operation */
static PyObject *ids_binop(PyObject *a, PyObject *b, int which) {
    if (!(IS_IDS(a) || PyAnySet_Check(a)) || !(IS_IDS(b) || PyAnySet_Check(b))) Py_RETURN_NOTIMPLEMENTED;
    if (!IS_IDS(a) || !IS_IDS(b)) {
        PyObject *fa = IS_IDS(a) ? ids_frozenset(a) : (Py_INCREF(a), a);
        PyObject *fb = fa ? (IS_IDS(b) ? ids_frozenset(b) : (Py_INCREF(b), b)) : NULL;
        PyObject *r = NULL;
        if (fb) r = which == 0 ? PyNumber_Or(fa, fb) : which == 1 ? PyNumber_And(fa, fb) : PyNumber_Subtract(fa, fb);
        Py_XDECREF(fa); Py_XDECREF(fb);
        return r;
    }
    const Py_ssize_t *x = IDS_V(a), *y = IDS_V(b);
    Py_ssize_t nx = IDS_N(a), ny = IDS_N(b), i = 0, j = 0, m = 0;
    Py_ssize_t buf[64], *out = buf;
    if (nx + ny > 64) {
        out = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(nx + ny));
        if (!out) return PyErr_NoMemory();
    }
    if (which == 0) { int c = 0; m = union_sorted(x, nx, y, ny, out, &c); }
    else {
        while (i < nx && j < ny) {
            if (x[i] < y[j]) { if (which == 2) out[m++] = x[i]; i++; }
            else if (y[j] < x[i]) j++;
            else { if (which == 1) out[m++] = x[i]; i++; j++; }
        }
        if (which == 2) while (i < nx) out[m++] = x[i++];
    }
    PyObject *r = ids_new(out, m);
    if (out != buf) PyMem_Free(out);
    return r;
}

static PyObject *ids_or(PyObject *a, PyObject *b) { return ids_binop(a, b, 0); }
static PyObject *ids_and(PyObject *a, PyObject *b) { return ids_binop(a, b, 1); }
static PyObject *ids_sub(PyObject *a, PyObject *b) { return ids_binop(a, b, 2); }

static PyObject *ids_isdisjoint(PyObject *s, PyObject *other) {
    if (IS_IDS(other)) return PyBool_FromLong(!meets(IDS_V(s), IDS_N(s), IDS_V(other), IDS_N(other)));
    PyObject *f = ids_frozenset(s);
    if (!f) return NULL;
    PyObject *r = PyObject_CallMethod(f, "isdisjoint", "O", other);
    Py_DECREF(f);
    return r;
}

static PyObject *ids_reduce(PyObject *s, PyObject *unused) {
    PyObject *t = ids_tuple(s);
    if (!t) return NULL;
    PyObject *r = Py_BuildValue("(O(N))", (PyObject *)&PyFrozenSet_Type, t);
    return r;
}

static PyObject *ids_repr(PyObject *s) {
    if (IDS_N(s) == 0) return PyUnicode_FromString("ids()");
    PyObject *l = PyList_New(0);
    if (!l) return NULL;
    for (Py_ssize_t i = 0; i < IDS_N(s); i++) {
        PyObject *v = cached_int(IDS_V(s)[i]);
        if (!v || PyList_Append(l, v) < 0) { Py_XDECREF(v); Py_DECREF(l); return NULL; }
        Py_DECREF(v);
    }
    PyObject *r = PyUnicode_FromFormat("ids(%R)", l);
    Py_DECREF(l);
    return r;
}

static PyObject *ids_py_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
    PyObject *it = NULL;
    if (!PyArg_ParseTuple(args, "|O:ids", &it)) return NULL;
    if (!it) { Py_INCREF(EMPTY_IDS); return EMPTY_IDS; }
    PyObject *seq = PySequence_List(it);
    if (!seq) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(seq);
    Py_ssize_t *buf = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(n ? n : 1));
    if (!buf) { Py_DECREF(seq); return PyErr_NoMemory(); }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *x = PyList_GET_ITEM(seq, i);
        if (!PyLong_Check(x)) {
            PyErr_Format(PyExc_TypeError, "ids() takes ints, got %.100s", Py_TYPE(x)->tp_name);
            PyMem_Free(buf); Py_DECREF(seq); return NULL;
        }
        buf[i] = PyLong_AsSsize_t(x);
        if (buf[i] < 0) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "ids() takes non-negative ints");
            PyMem_Free(buf); Py_DECREF(seq); return NULL;
        }
    }
    PyObject *r = ids_from(buf, n);
    PyMem_Free(buf);
    Py_DECREF(seq);
    return r;
}

static PyNumberMethods ids_as_number = {
    .nb_subtract = ids_sub,
    .nb_and = ids_and,
    .nb_or = ids_or,
};

static PySequenceMethods ids_as_sequence = {
    .sq_length = ids_len,
    .sq_contains = ids_contains,
};

static PyMethodDef ids_methods[] = {
    {"isdisjoint", (PyCFunction)ids_isdisjoint, METH_O, "no id in common"},
    {"__reduce__", (PyCFunction)ids_reduce, METH_NOARGS, "pickles as a frozenset"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject IdSetType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "nsl_engine._topk.ids",
    .tp_basicsize = offsetof(IdSet, ids),
    .tp_itemsize = sizeof(Py_ssize_t),
    .tp_repr = ids_repr,
    .tp_as_number = &ids_as_number,
    .tp_as_sequence = &ids_as_sequence,
    .tp_hash = ids_hash,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "ids(iterable=()): an immutable set of non-negative ints, equal to and hashing as the frozenset",
    .tp_richcompare = ids_richcompare,
    .tp_iter = ids_iter,
    .tp_methods = ids_methods,
    .tp_new = ids_py_new,
};

/* clause_prob over sorted id arrays: the fold over codes 2f (positive) / 2f + 1 (negative) in order */
static double lits_prob(const Py_ssize_t *pos, Py_ssize_t np, const Py_ssize_t *neg, Py_ssize_t nn, PyObject *probs) {
    Py_ssize_t i = 0, j = 0;
    double p = 1.0;
    while (i < np || j < nn) {
        if (j >= nn || (i < np && 2 * pos[i] < 2 * neg[j] + 1)) p *= fact_prob(probs, pos[i++]);
        else { p *= 1.0 - fact_prob(probs, neg[j]); j++; }
    }
    return p;
}

/* Scallop's clause_probability: fold over literals sorted by fact id. -1 with an exception on error. */
static double clause_prob(PyObject *pos, PyObject *neg, PyObject *probs) {
    View P, N;
    if (view(&P, pos) < 0) return -1.0;
    if (view(&N, neg) < 0) { view_done(&P); return -1.0; }
    double p = lits_prob(P.v, P.n, N.v, N.n, probs);
    view_done(&P); view_done(&N);
    return p;
}

/* Are the clause sets a and b disjoint? 1 / 0 / -1 error */
static int disjoint(PyObject *a, PyObject *b) {
    if (SZ(a) == 0 || SZ(b) == 0) return 1;
    if (IS_IDS(a) && IS_IDS(b)) return !meets(IDS_V(a), IDS_N(a), IDS_V(b), IDS_N(b));
    View A, B;
    if (view(&A, a) < 0) return -1;
    if (view(&B, b) < 0) { view_done(&A); return -1; }
    int r = !meets(A.v, A.n, B.v, B.n);
    view_done(&A); view_done(&B);
    return r;
}

/* a | b as an IdSet, sharing an operand when the other is empty (new reference). */
static PyObject *set_union(PyObject *a, PyObject *b) {
    if (SZ(b) == 0) { Py_INCREF(a); return a; }
    if (SZ(a) == 0) { Py_INCREF(b); return b; }
    View A, B;
    if (view(&A, a) < 0) return NULL;
    if (view(&B, b) < 0) { view_done(&A); return NULL; }
    Py_ssize_t buf[64], *out = buf;
    PyObject *r = NULL;
    if (A.n + B.n > 64 && !(out = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(A.n + B.n)))) PyErr_NoMemory();
    else {
        int common = 0;
        r = ids_new(out, union_sorted(A.v, A.n, B.v, B.n, out, &common));
        if (out != buf) PyMem_Free(out);
    }
    view_done(&A); view_done(&B);
    return r;
}

/* how many ids two sets share; for pos sets, only those of facts in an exclusive set (groups >= 0). -1 error */
static Py_ssize_t common_count(PyObject *a, PyObject *b, PyObject *groups) {
    View A, B;
    if (view(&A, a) < 0) return -1;
    if (view(&B, b) < 0) { view_done(&A); return -1; }
    Py_ssize_t i = 0, j = 0, c = 0;
    while (i < A.n && j < B.n) {
        if (A.v[i] < B.v[j]) i++;
        else if (B.v[j] < A.v[i]) j++;
        else { if (!groups || fact_group(groups, A.v[i]) >= 0) c++; i++; j++; }
    }
    view_done(&A); view_done(&B);
    return c;
}

/* _chain(r1, r2): () empty, (rid, chain) applied rule, (chain, chain) conjunction. New reference. */
static PyObject *chain(PyObject *r1, PyObject *r2) {
    if (PyTuple_GET_SIZE(r1) == 0) { Py_INCREF(r2); return r2; }
    if (PyTuple_GET_SIZE(r2) == 0 || r1 == r2) { Py_INCREF(r1); return r1; }
    return PyTuple_Pack(2, r1, r2);
}

static PyObject *make_clause(double p, PyObject *pos, PyObject *neg, PyObject *g, PyObject *ch) {
    PyObject *pf = PyFloat_FromDouble(p);
    if (!pf) return NULL;
    PyObject *t = PyTuple_New(5);
    if (!t) { Py_DECREF(pf); return NULL; }
    PyTuple_SET_ITEM(t, 0, pf);
    Py_INCREF(pos); PyTuple_SET_ITEM(t, 1, pos);
    Py_INCREF(neg); PyTuple_SET_ITEM(t, 2, neg);
    Py_INCREF(g); PyTuple_SET_ITEM(t, 3, g);
    Py_INCREF(ch); PyTuple_SET_ITEM(t, 4, ch);
    return t;
}

#define C_P(c) PyFloat_AS_DOUBLE(PyTuple_GET_ITEM((c), 0))
#define C_POS(c) PyTuple_GET_ITEM((c), 1)
#define C_NEG(c) PyTuple_GET_ITEM((c), 2)
#define C_G(c) PyTuple_GET_ITEM((c), 3)
#define C_R(c) PyTuple_GET_ITEM((c), 4)

/* provenance._merge: new reference, Py_None (new ref) when contradictory / conflicting, NULL on error */
static PyObject *merge(PyObject *c1, PyObject *c2, PyObject *probs, PyObject *groups) {
    PyObject *pos1 = C_POS(c1), *neg1 = C_NEG(c1), *g1 = C_G(c1), *r1 = C_R(c1);
    PyObject *pos2 = C_POS(c2), *neg2 = C_NEG(c2), *g2 = C_G(c2), *r2 = C_R(c2);
    if (SZ(pos1) == 0 && SZ(neg1) == 0) {
        if (PyTuple_GET_SIZE(r1) == 0) { Py_INCREF(c2); return c2; }
        PyObject *ch = chain(r1, r2);
        if (!ch) return NULL;
        PyObject *res = make_clause(C_P(c2), pos2, neg2, g2, ch);
        Py_DECREF(ch);
        return res;
    }
    if (SZ(pos2) == 0 && SZ(neg2) == 0) {
        if (PyTuple_GET_SIZE(r2) == 0) { Py_INCREF(c1); return c1; }
        PyObject *ch = chain(r1, r2);
        if (!ch) return NULL;
        PyObject *res = make_clause(C_P(c1), pos1, neg1, g1, ch);
        Py_DECREF(ch);
        return res;
    }
    int d;
    if (SZ(neg2)) { d = disjoint(pos1, neg2); if (d < 0) return NULL; if (!d) Py_RETURN_NONE; }
    if (SZ(neg1)) { d = disjoint(pos2, neg1); if (d < 0) return NULL; if (!d) Py_RETURN_NONE; }
    PyObject *g;
    if (SZ(g1) && SZ(g2)) {
        /* |g1 | g2| < |g1| + |g2| - shared (facts of one exclusive set in both): a conflict */
        Py_ssize_t inter = common_count(g1, g2, NULL);
        if (inter < 0) return NULL;
        if (inter) {
            Py_ssize_t shared = common_count(pos1, pos2, groups);
            if (shared < 0) return NULL;
            if (inter > shared) Py_RETURN_NONE;
        }
        g = set_union(g1, g2);
        if (!g) return NULL;
    } else {
        g = SZ(g1) ? g1 : g2;
        Py_INCREF(g);
    }
    int dp = disjoint(pos1, pos2);
    if (dp < 0) { Py_DECREF(g); return NULL; }
    int dn = 1;
    if (SZ(neg1) && SZ(neg2)) { dn = disjoint(neg1, neg2); if (dn < 0) { Py_DECREF(g); return NULL; } }
    PyObject *pos = set_union(pos1, pos2);
    if (!pos) { Py_DECREF(g); return NULL; }
    PyObject *neg = set_union(neg1, neg2);
    if (!neg) { Py_DECREF(g); Py_DECREF(pos); return NULL; }
    double p;
    if (dp && dn) {
        p = C_P(c1) * C_P(c2);
    } else {
        p = clause_prob(pos, neg, probs);
        if (p < 0 && PyErr_Occurred()) { Py_DECREF(g); Py_DECREF(pos); Py_DECREF(neg); return NULL; }
    }
    PyObject *ch = chain(r1, r2);
    PyObject *res = ch ? make_clause(p, pos, neg, g, ch) : NULL;
    Py_XDECREF(ch);
    Py_DECREF(g); Py_DECREF(pos); Py_DECREF(neg);
    return res;
}

/* ------------------------------------------------------------------ dedup + stable sort + truncate */

typedef struct {
    PyObject *c;     /* borrowed clause (owned by the caller's list) */
    Py_hash_t h;     /* hash of (pos, neg) */
    double p;
    long rid;        /* add_many_rules: rule of the derivation */
    Py_ssize_t idx;  /* original order */
} Item;

typedef struct {
    Item *items;
    Py_ssize_t n, cap;
    Item stack[32];
} Items;

static void items_init(Items *it) { it->items = it->stack; it->n = 0; it->cap = 32; }
static void items_free(Items *it) { if (it->items != it->stack) PyMem_Free(it->items); }

static int items_push(Items *it, PyObject *c, long rid) {
    Py_hash_t h1 = PyObject_Hash(C_POS(c));
    if (h1 == -1) return -1;
    Py_hash_t h2 = PyObject_Hash(C_NEG(c));
    if (h2 == -1) return -1;
    Py_hash_t h = h1 * 1000003 ^ h2;
    for (Py_ssize_t i = 0; i < it->n; i++) {
        if (it->items[i].h != h) continue;
        int e = PyObject_RichCompareBool(C_POS(it->items[i].c), C_POS(c), Py_EQ);
        if (e < 0) return -1;
        if (!e) continue;
        e = PyObject_RichCompareBool(C_NEG(it->items[i].c), C_NEG(c), Py_EQ);
        if (e < 0) return -1;
        if (e) return 0; /* duplicate: keep the first */
    }
    if (it->n == it->cap) {
        Py_ssize_t ncap = it->cap * 2;
        Item *nw = PyMem_Malloc(sizeof(Item) * ncap);
        if (!nw) { PyErr_NoMemory(); return -1; }
        memcpy(nw, it->items, sizeof(Item) * it->n);
        if (it->items != it->stack) PyMem_Free(it->items);
        it->items = nw;
        it->cap = ncap;
    }
    Item *x = &it->items[it->n];
    x->c = c; x->h = h; x->p = C_P(c); x->rid = rid; x->idx = it->n;
    it->n++;
    return 0;
}

/* stable insertion sort by descending p */
static void items_sort(Items *it) {
    for (Py_ssize_t i = 1; i < it->n; i++) {
        Item x = it->items[i];
        Py_ssize_t j = i - 1;
        while (j >= 0 && it->items[j].p < x.p) {
            it->items[j + 1] = it->items[j];
            j--;
        }
        it->items[j + 1] = x;
    }
}

static int cmp_idx(const void *a, const void *b) {
    Py_ssize_t x = ((const Item *)a)->idx, y = ((const Item *)b)->idx;
    return (x > y) - (x < y);
}

/*
 * Sort like provenance._sort_truncate: by approximate probability; when two are within TIE_RTOL,
 * recompute every probability exactly (the clause objects are replaced: *exact set) and sort the
 * original order again. exact_holder keeps the new clause objects alive.
 */
static int items_sort_exact(Items *it, PyObject *probs, PyObject **exact_holder) {
    if (it->n <= 1) return 0;
    items_sort(it);
    int tie = 0;
    for (Py_ssize_t i = 1; i < it->n; i++) {
        double prev = it->items[i - 1].p, p = it->items[i].p;
        if (prev - p <= TIE_RTOL * prev) { tie = 1; break; }
    }
    if (!tie) return 0;
    qsort(it->items, (size_t)it->n, sizeof(Item), cmp_idx);
    PyObject *holder = PyList_New(it->n);
    if (!holder) return -1;
    for (Py_ssize_t i = 0; i < it->n; i++) {
        PyObject *c = it->items[i].c;
        double p = clause_prob(C_POS(c), C_NEG(c), probs);
        if (p < 0 && PyErr_Occurred()) { Py_DECREF(holder); return -1; }
        PyObject *nc = make_clause(p, C_POS(c), C_NEG(c), C_G(c), C_R(c));
        if (!nc) { Py_DECREF(holder); return -1; }
        PyList_SET_ITEM(holder, i, nc);
        it->items[i].c = nc;
        it->items[i].p = p;
    }
    items_sort(it);
    *exact_holder = holder;
    return 0;
}

static PyObject *items_to_tag(Items *it, Py_ssize_t k, int attach) {
    Py_ssize_t n = it->n < k ? it->n : k;
    PyObject *t = PyTuple_New(n);
    if (!t) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *c = it->items[i].c;
        if (attach && it->items[i].rid >= 0) {
            PyObject *rid = PyLong_FromLong(it->items[i].rid);
            if (!rid) { Py_DECREF(t); return NULL; }
            PyObject *ch = PyTuple_Pack(2, rid, C_R(c));
            Py_DECREF(rid);
            if (!ch) { Py_DECREF(t); return NULL; }
            PyObject *nc = make_clause(PyFloat_AS_DOUBLE(PyTuple_GET_ITEM(c, 0)), C_POS(c), C_NEG(c), C_G(c), ch);
            Py_DECREF(ch);
            if (!nc) { Py_DECREF(t); return NULL; }
            PyTuple_SET_ITEM(t, i, nc);
        } else {
            Py_INCREF(c);
            PyTuple_SET_ITEM(t, i, c);
        }
    }
    return t;
}

/* ------------------------------------------------------------------ exported operations */

/* mult(k, probs, groups, a, b) */
static PyObject *py_mult(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) { PyErr_SetString(PyExc_TypeError, "mult(k, probs, groups, a, b)"); return NULL; }
    PyObject *a = args[3], *b = args[4], *probs = args[1], *groups = args[2];
    Py_ssize_t k = PyLong_AsSsize_t(args[0]);
    Py_ssize_t na = PyTuple_GET_SIZE(a), nb = PyTuple_GET_SIZE(b);
    if (na == 0 || nb == 0) { Py_INCREF(EMPTY_TUPLE); return EMPTY_TUPLE; }
    if (na == 1 && nb == 1) {
        PyObject *c = merge(PyTuple_GET_ITEM(a, 0), PyTuple_GET_ITEM(b, 0), probs, groups);
        if (!c) return NULL;
        if (c == Py_None) { Py_DECREF(c); Py_INCREF(EMPTY_TUPLE); return EMPTY_TUPLE; }
        PyObject *t = PyTuple_Pack(1, c);
        Py_DECREF(c);
        return t;
    }
    PyObject *keep = PyList_New(0); /* owns merged clauses */
    if (!keep) return NULL;
    Items it;
    items_init(&it);
    PyObject *exact = NULL, *res = NULL;
    for (Py_ssize_t i = 0; i < na; i++) {
        for (Py_ssize_t j = 0; j < nb; j++) {
            PyObject *c = merge(PyTuple_GET_ITEM(a, i), PyTuple_GET_ITEM(b, j), probs, groups);
            if (!c) goto done;
            if (c == Py_None) { Py_DECREF(c); continue; }
            if (PyList_Append(keep, c) < 0) { Py_DECREF(c); goto done; }
            Py_DECREF(c);
            if (items_push(&it, c, -1) < 0) goto done;
        }
    }
    if (items_sort_exact(&it, probs, &exact) < 0) goto done;
    res = items_to_tag(&it, k, 0);
done:
    items_free(&it);
    Py_XDECREF(exact);
    Py_DECREF(keep);
    return res;
}

/* add(k, probs, a, b) */
static PyObject *py_add(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) { PyErr_SetString(PyExc_TypeError, "add(k, probs, a, b)"); return NULL; }
    PyObject *a = args[2], *b = args[3], *probs = args[1];
    Py_ssize_t k = PyLong_AsSsize_t(args[0]);
    Py_ssize_t na = PyTuple_GET_SIZE(a), nb = PyTuple_GET_SIZE(b);
    if (nb == 0 && na == 1) { Py_INCREF(a); return a; }
    if (na == 0 && nb == 1) { Py_INCREF(b); return b; }
    Items it;
    items_init(&it);
    PyObject *exact = NULL, *res = NULL;
    for (Py_ssize_t i = 0; i < na; i++) if (items_push(&it, PyTuple_GET_ITEM(a, i), -1) < 0) goto done;
    for (Py_ssize_t i = 0; i < nb; i++) if (items_push(&it, PyTuple_GET_ITEM(b, i), -1) < 0) goto done;
    if (items_sort_exact(&it, probs, &exact) < 0) goto done;
    res = items_to_tag(&it, k, 0);
done:
    items_free(&it);
    Py_XDECREF(exact);
    return res;
}

/* with_rule(t, rid): the same as TopKProofsProvenance.with_rule */
static PyObject *with_rule_impl(PyObject *t, PyObject *rid) {
    Py_ssize_t n = PyTuple_GET_SIZE(t);
    if (n == 1) {
        PyObject *c = PyTuple_GET_ITEM(t, 0);
        PyObject *ch = PyTuple_Pack(2, rid, C_R(c));
        if (!ch) return NULL;
        PyObject *res;
        if (SZ(C_POS(c)) == 0 && SZ(C_NEG(c)) == 0) {
            PyObject *one = make_clause(1.0, EMPTY, EMPTY, EMPTY, ch);
            Py_DECREF(ch);
            if (!one) return NULL;
            PyObject *inner = PyTuple_Pack(1, one);
            Py_DECREF(one);
            if (!inner) return NULL;
            res = PyObject_CallOneArg((PyObject *)CERTAIN, inner);
            Py_DECREF(inner);
            return res;
        }
        PyObject *nc = make_clause(C_P(c), C_POS(c), C_NEG(c), C_G(c), ch);
        Py_DECREF(ch);
        if (!nc) return NULL;
        res = PyTuple_Pack(1, nc);
        Py_DECREF(nc);
        return res;
    }
    PyObject *out = PyTuple_New(n);
    if (!out) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *c = PyTuple_GET_ITEM(t, i);
        PyObject *ch = PyTuple_Pack(2, rid, C_R(c));
        if (!ch) { Py_DECREF(out); return NULL; }
        PyObject *nc = make_clause(C_P(c), C_POS(c), C_NEG(c), C_G(c), ch);
        Py_DECREF(ch);
        if (!nc) { Py_DECREF(out); return NULL; }
        PyTuple_SET_ITEM(out, i, nc);
    }
    return out;
}

static PyObject *py_with_rule(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) { PyErr_SetString(PyExc_TypeError, "with_rule(t, rid)"); return NULL; }
    return with_rule_impl(args[0], args[1]);
}

/* add_many_rules(k, probs, tags, rids) */
static PyObject *py_add_many_rules(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) { PyErr_SetString(PyExc_TypeError, "add_many_rules(k, probs, tags, rids)"); return NULL; }
    PyObject *tags = args[2], *rids = args[3], *probs = args[1];
    Py_ssize_t k = PyLong_AsSsize_t(args[0]);
    Py_ssize_t n = PyList_GET_SIZE(tags);
    if (n == 1) {
        PyObject *t = PyList_GET_ITEM(tags, 0);
        PyObject *rid = PyList_GET_ITEM(rids, 0);
        if (PyLong_AsLong(rid) < 0) { Py_INCREF(t); return t; }
        return with_rule_impl(t, rid);
    }
    Items it;
    items_init(&it);
    PyObject *exact = NULL, *res = NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *t = PyList_GET_ITEM(tags, i);
        long rid = PyLong_AsLong(PyList_GET_ITEM(rids, i));
        for (Py_ssize_t j = 0; j < PyTuple_GET_SIZE(t); j++)
            if (items_push(&it, PyTuple_GET_ITEM(t, j), rid) < 0) goto done;
    }
    if (items_sort_exact(&it, probs, &exact) < 0) goto done;
    res = items_to_tag(&it, k, 1);
done:
    items_free(&it);
    Py_XDECREF(exact);
    return res;
}

/* ------------------------------------------------------------------ negation: cnf2dnf_k */

typedef struct { Py_ssize_t f; int sign; double lp; } Lit; /* sign 1 = positive literal */

typedef struct {
    double p;
    Py_ssize_t *idx;   /* n indices */
    int valid;
    Py_ssize_t nlit;
    Py_ssize_t *codes; /* deduplicated sorted literal codes 2f (+1 if negative) */
    Py_ssize_t *ms;    /* the n chosen literal codes, sorted, with repeats (successors update it in O(n)) */
} Elem;

typedef struct {
    Lit **cnf;
    Py_ssize_t *lens;
    Py_ssize_t n;
    PyObject *probs;
    Py_ssize_t **pool;     /* free element buffers (3n ids each), reused instead of freed */
    Py_ssize_t npool, cappool;
} Cnf;

static Py_ssize_t *elem_buf(Cnf *cnf) {
    if (cnf->npool) return cnf->pool[--cnf->npool];
    Py_ssize_t *b = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)(3 * cnf->n));
    if (!b) PyErr_NoMemory();
    return b;
}

static void elem_release(Cnf *cnf, Py_ssize_t *b) {
    if (!b) return;
    if (cnf->npool == cnf->cappool) {
        Py_ssize_t ncap = cnf->cappool ? 2 * cnf->cappool : 16;
        Py_ssize_t **np = PyMem_Realloc(cnf->pool, sizeof(Py_ssize_t *) * (size_t)ncap);
        if (!np) { PyMem_Free(b); return; }
        cnf->pool = np;
        cnf->cappool = ncap;
    }
    cnf->pool[cnf->npool++] = b;
}

static inline Py_ssize_t lit_code(const Lit *l) { return 2 * l->f + (l->sign ? 0 : 1); }

/* valid / p of e from its sorted multiset ms (the fold make() does in provenance.py over the
 * distinct codes); the distinct codes themselves are written by elem_codes, for popped elements only */
static void elem_finish(Cnf *cnf, Elem *e) {
    Py_ssize_t n = cnf->n, prev = -1;
    e->valid = 1;
    e->nlit = -1;
    double p = 1.0;
    for (Py_ssize_t j = 0; j < n; j++) {
        Py_ssize_t c = e->ms[j];
        if (c == prev) continue;
        Py_ssize_t f = c >> 1;
        if (prev >= 0 && (prev >> 1) == f) e->valid = 0;
        double q = fact_prob(cnf->probs, f);
        p *= (c & 1) ? 1.0 - q : q;
        prev = c;
    }
    e->p = p;
}

/* codes / nlit of e: its distinct literal codes, ascending */
static void elem_codes(Cnf *cnf, Elem *e) {
    Py_ssize_t n = cnf->n, m = 0;
    for (Py_ssize_t j = 0; j < n; j++) {
        if (m && e->codes[m - 1] == e->ms[j]) continue;
        e->codes[m++] = e->ms[j];
    }
    e->nlit = m;
}

/* make(indices) -> 1 ok, 0 out of range, -1 error */
static int make_elem(Cnf *cnf, const Py_ssize_t *indices, Elem *e) {
    Py_ssize_t n = cnf->n;
    e->idx = elem_buf(cnf);
    if (!e->idx) return -1;
    e->codes = e->idx + n;
    e->ms = e->codes + n;
    for (Py_ssize_t j = 0; j < n; j++) {
        Py_ssize_t ij = indices[j];
        if (ij >= cnf->lens[j]) { elem_release(cnf, e->idx); e->idx = NULL; return 0; }
        e->idx[j] = ij;
        e->ms[j] = lit_code(&cnf->cnf[j][ij]);
    }
    sort_codes(e->ms, n);
    elem_finish(cnf, e);
    return 1;
}

/* make(cur.indices with index i advanced by one): the same element make_elem would build, its
 * sorted codes updated from cur's (one code out, one in) instead of sorted again */
static int succ_elem(Cnf *cnf, const Elem *cur, Py_ssize_t i, Elem *e) {
    Py_ssize_t n = cnf->n, ij = cur->idx[i] + 1;
    if (ij >= cnf->lens[i]) return 0;
    e->idx = elem_buf(cnf);
    if (!e->idx) return -1;
    e->codes = e->idx + n;
    e->ms = e->codes + n;
    memcpy(e->idx, cur->idx, sizeof(Py_ssize_t) * (size_t)n);
    e->idx[i] = ij;
    Py_ssize_t old = lit_code(&cnf->cnf[i][ij - 1]), nw = lit_code(&cnf->cnf[i][ij]), w = 0;
    int removed = 0, inserted = 0;
    for (Py_ssize_t r = 0; r < n; r++) {
        Py_ssize_t c = cur->ms[r];
        if (!removed && c == old) { removed = 1; continue; }
        if (!inserted && nw <= c) { e->ms[w++] = nw; inserted = 1; }
        e->ms[w++] = c;
    }
    if (!inserted) e->ms[w++] = nw;
    elem_finish(cnf, e);
    return 1;
}

/* Rust's BinaryHeap (max-heap on p), exact push / pop order */
typedef struct { Elem *data; Py_ssize_t n, cap; } Heap;

static int heap_push(Heap *h, Elem e) {
    if (h->n == h->cap) {
        Py_ssize_t ncap = h->cap ? h->cap * 2 : 16;
        Elem *nd = PyMem_Realloc(h->data, sizeof(Elem) * (size_t)ncap);
        if (!nd) { PyErr_NoMemory(); return -1; }
        h->data = nd; h->cap = ncap;
    }
    Py_ssize_t pos = h->n++;
    while (pos > 0) {
        Py_ssize_t parent = (pos - 1) / 2;
        if (e.p <= h->data[parent].p) break;
        h->data[pos] = h->data[parent];
        pos = parent;
    }
    h->data[pos] = e;
    return 0;
}

static int heap_pop(Heap *h, Elem *out) {
    if (h->n == 0) return 0;
    Elem last = h->data[--h->n];
    if (h->n == 0) { *out = last; return 1; }
    *out = h->data[0];
    Py_ssize_t end = h->n, pos = 0, child = 1;
    while (child <= end - 2) {
        if (h->data[child].p <= h->data[child + 1].p) child++;
        h->data[pos] = h->data[child];
        pos = child;
        child = 2 * pos + 1;
    }
    if (child == end - 1) { h->data[pos] = h->data[child]; pos = child; }
    while (pos > 0) {
        Py_ssize_t parent = (pos - 1) / 2;
        if (last.p <= h->data[parent].p) break;
        h->data[pos] = h->data[parent];
        pos = parent;
    }
    h->data[pos] = last;
    return 1;
}

/* A valid element as a clause, or Py_None (new ref) when two positive facts share an exclusive set. */
static PyObject *elem_clause(Elem *e, PyObject *groups) {
    Py_ssize_t pos_ids[64], neg_ids[64], gids[64];
    Py_ssize_t *pbuf = pos_ids, *nbuf = neg_ids, *gbuf = gids;
    if (e->nlit > 64) {
        pbuf = PyMem_Malloc(sizeof(Py_ssize_t) * 3 * (size_t)e->nlit);
        if (!pbuf) { PyErr_NoMemory(); return NULL; }
        nbuf = pbuf + e->nlit; gbuf = nbuf + e->nlit;
    }
    Py_ssize_t np = 0, nn = 0, ng = 0;
    PyObject *res = NULL;
    for (Py_ssize_t j = 0; j < e->nlit; j++) {
        Py_ssize_t f = e->codes[j] >> 1;
        if (e->codes[j] & 1) nbuf[nn++] = f;
        else {
            pbuf[np++] = f;
            long g = fact_group(groups, f);
            if (g >= 0) {
                for (Py_ssize_t i = 0; i < ng; i++) if (gbuf[i] == g) { Py_INCREF(Py_None); res = Py_None; goto out; }
                gbuf[ng++] = g;
            }
        }
    }
    {
        /* codes ascend, so do the positive and the negative ids; group ids are sorted here */
        PyObject *ps = ids_new(pbuf, np), *ns = NULL, *gs = NULL;
        if (ps) ns = ids_new(nbuf, nn);
        if (ns) gs = ids_from(gbuf, ng);
        if (gs) res = make_clause(e->p, ps, ns, gs, EMPTY_TUPLE);
        Py_XDECREF(ps); Py_XDECREF(ns); Py_XDECREF(gs);
    }
out:
    if (pbuf != pos_ids) PyMem_Free(pbuf);
    return res;
}

/* negate(k, probs, groups, t): provenance.TopKProofsProvenance.negate */
static PyObject *py_negate(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4) { PyErr_SetString(PyExc_TypeError, "negate(k, probs, groups, t)"); return NULL; }
    PyObject *t = args[3], *probs = args[1], *groups = args[2];
    Py_ssize_t k = PyLong_AsSsize_t(args[0]);
    Py_ssize_t n = PyTuple_GET_SIZE(t);
    PyObject *result = NULL;
    if (n == 0) {
        /* no proof: the negation is certain (`one`) */
        PyObject *one = make_clause(1.0, EMPTY, EMPTY, EMPTY, EMPTY_TUPLE);
        if (!one) return NULL;
        PyObject *inner = PyTuple_Pack(1, one);
        Py_DECREF(one);
        if (!inner) return NULL;
        result = PyObject_CallOneArg((PyObject *)CERTAIN, inner);
        Py_DECREF(inner);
        return result;
    }
    Py_ssize_t total = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *c = PyTuple_GET_ITEM(t, i);
        Py_ssize_t len = SZ(C_POS(c)) + SZ(C_NEG(c));
        /* a certain proof: its negation is false */
        if (len == 0) { Py_INCREF(EMPTY_TUPLE); return EMPTY_TUPLE; }
        total += len;
    }
    /* the CNF: every clause's literals in one block (on the stack for small tags) */
    Lit *cnf_stack[16], lit_stack[64];
    Py_ssize_t len_stack[16];
    Cnf cnf;
    cnf.n = n; cnf.probs = probs; cnf.pool = NULL; cnf.npool = cnf.cappool = 0;
    cnf.cnf = n <= 16 ? cnf_stack : PyMem_Calloc((size_t)n, sizeof(Lit *));
    cnf.lens = n <= 16 ? len_stack : PyMem_Calloc((size_t)n, sizeof(Py_ssize_t));
    Lit *lit_block = total <= 64 ? lit_stack : PyMem_Malloc(sizeof(Lit) * (size_t)total);
    Heap heap = {NULL, 0, 0};
    Py_ssize_t *visited = NULL, nvis = 0, capvis = 0;
    PyObject *out = NULL;
    if (!cnf.cnf || !cnf.lens || !lit_block) { PyErr_NoMemory(); goto fail; }
    for (Py_ssize_t i = 0, off = 0; i < n; i++) {
        PyObject *c = PyTuple_GET_ITEM(t, i);
        View P, N;
        if (view(&P, C_POS(c)) < 0) goto fail;
        if (view(&N, C_NEG(c)) < 0) { view_done(&P); goto fail; }
        Py_ssize_t len = P.n + N.n;
        if (off + len > total) { view_done(&P); view_done(&N); PyErr_SetString(PyExc_RuntimeError, "negate: set size"); goto fail; }
        Lit *lits = lit_block + off;
        off += len;
        /* sorted by fact id (a positive literal first, as Python's stable sort of pos + neg), then
           stably by literal probability, most probable first */
        {
            Py_ssize_t a = 0, b = 0, m = 0;
            while (a < P.n || b < N.n) {
                if (b >= N.n || (a < P.n && P.v[a] <= N.v[b])) { lits[m].f = P.v[a++]; lits[m++].sign = 0; }
                else { lits[m].f = N.v[b++]; lits[m++].sign = 1; }
            }
        }
        view_done(&P); view_done(&N);
        for (Py_ssize_t j = 0; j < len; j++) {
            double q = fact_prob(probs, lits[j].f);
            lits[j].lp = lits[j].sign ? q : 1.0 - q;
        }
        for (Py_ssize_t x = 1; x < len; x++) {
            Lit v = lits[x];
            Py_ssize_t y = x - 1;
            while (y >= 0 && lits[y].lp < v.lp) { lits[y + 1] = lits[y]; y--; }
            lits[y + 1] = v;
        }
        cnf.cnf[i] = lits;
        cnf.lens[i] = len;
    }
    out = PyList_New(0);
    if (!out) goto fail;
    if (n == 1) {
        Py_ssize_t len = cnf.lens[0] < k ? cnf.lens[0] : k;
        for (Py_ssize_t j = 0; j < len; j++) {
            Lit *l = &cnf.cnf[0][j];
            Py_ssize_t id = l->f;
            PyObject *c;
            if (l->sign) {
                long g = fact_group(groups, id);
                Py_ssize_t gid = g;
                PyObject *ps = ids_new(&id, 1);
                PyObject *gs = ps ? (g >= 0 ? ids_new(&gid, 1) : (Py_INCREF(EMPTY), EMPTY)) : NULL;
                c = gs ? make_clause(fact_prob(probs, id), ps, EMPTY, gs, EMPTY_TUPLE) : NULL;
                Py_XDECREF(ps); Py_XDECREF(gs);
            } else {
                PyObject *ns = ids_new(&id, 1);
                c = ns ? make_clause(1.0 - fact_prob(probs, id), EMPTY, ns, EMPTY, EMPTY_TUPLE) : NULL;
                Py_XDECREF(ns);
            }
            if (!c || PyList_Append(out, c) < 0) { Py_XDECREF(c); goto fail; }
            Py_DECREF(c);
        }
    } else {
        Py_ssize_t *zero = PyMem_Calloc((size_t)n, sizeof(Py_ssize_t));
        if (!zero) { PyErr_NoMemory(); goto fail; }
        Elem e;
        int r = make_elem(&cnf, zero, &e);
        PyMem_Free(zero);
        if (r < 0) goto fail;
        if (heap_push(&heap, e) < 0) { PyMem_Free(e.idx); goto fail; }
        Py_ssize_t *nxt = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)n);
        if (!nxt) { PyErr_NoMemory(); goto fail; }
        while (PyList_GET_SIZE(out) < k) {
            Elem cur;
            if (!heap_pop(&heap, &cur)) break;
            int seen = 0;
            for (Py_ssize_t v = 0; v < nvis && !seen; v++)
                if (memcmp(visited + v * n, cur.idx, sizeof(Py_ssize_t) * (size_t)n) == 0) seen = 1;
            if (seen) { elem_release(&cnf, cur.idx); continue; }
            if (nvis == capvis) {
                Py_ssize_t ncap = capvis ? capvis * 2 : 16;
                Py_ssize_t *nv = PyMem_Realloc(visited, sizeof(Py_ssize_t) * (size_t)(ncap * n));
                if (!nv) { PyMem_Free(cur.idx); PyMem_Free(nxt); PyErr_NoMemory(); goto fail; }
                visited = nv; capvis = ncap;
            }
            memcpy(visited + nvis * n, cur.idx, sizeof(Py_ssize_t) * (size_t)n);
            nvis++;
            if (cur.valid) {
                elem_codes(&cnf, &cur);
                PyObject *c = elem_clause(&cur, groups);
                if (!c) { PyMem_Free(cur.idx); PyMem_Free(nxt); goto fail; }
                if (c != Py_None && PyList_Append(out, c) < 0) { Py_DECREF(c); PyMem_Free(cur.idx); PyMem_Free(nxt); goto fail; }
                Py_DECREF(c);
            }
            for (Py_ssize_t i = 0; i < n; i++) {
                Elem ne;
                int rr = succ_elem(&cnf, &cur, i, &ne);
                if (rr < 0) { PyMem_Free(cur.idx); PyMem_Free(nxt); goto fail; }
                if (rr == 1 && heap_push(&heap, ne) < 0) { PyMem_Free(ne.idx); PyMem_Free(cur.idx); PyMem_Free(nxt); goto fail; }
            }
            elem_release(&cnf, cur.idx);
        }
        PyMem_Free(nxt);
    }
    result = PyList_AsTuple(out);
fail:
    Py_XDECREF(out);
    for (Py_ssize_t i = 0; i < heap.n; i++) PyMem_Free(heap.data[i].idx);
    PyMem_Free(heap.data);
    for (Py_ssize_t i = 0; i < cnf.npool; i++) PyMem_Free(cnf.pool[i]);
    PyMem_Free(cnf.pool);
    PyMem_Free(visited);
    if (cnf.cnf != cnf_stack) PyMem_Free(cnf.cnf);
    if (cnf.lens != len_stack) PyMem_Free(cnf.lens);
    if (lit_block != lit_stack) PyMem_Free(lit_block);
    return result;
}

/* minus(k, probs, groups, a, b) = mult(a, negate(b)): Provenance.minus (topkproofs never drops) */
static PyObject *py_minus(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) { PyErr_SetString(PyExc_TypeError, "minus(k, probs, groups, a, b)"); return NULL; }
    PyObject *nargv[4] = {args[0], args[1], args[2], args[4]};
    PyObject *nb = py_negate(self, nargv, 4);
    if (!nb) return NULL;
    PyObject *margv[5] = {args[0], args[1], args[2], args[3], nb};
    PyObject *res = py_mult(self, margv, 5);
    Py_DECREF(nb);
    return res;
}

/* ------------------------------------------------------------------ weighted model counting */

typedef unsigned long long u64;
typedef struct { u64 p, n; } BClause;

static double conj_prob(u64 pm, u64 nm, const double *pr) {
    double p = 1.0;
    while (pm) { int i = __builtin_ctzll(pm); p *= pr[i]; pm &= pm - 1; }
    while (nm) { int i = __builtin_ctzll(nm); p *= 1.0 - pr[i]; nm &= nm - 1; }
    return p;
}

static int cmp_bclause(const void *a, const void *b) {
    const BClause *x = a, *y = b;
    if (x->p != y->p) return x->p < y->p ? -1 : 1;
    return (x->n > y->n) - (x->n < y->n);
}

/* Sorted, deduplicated copy of cl[0..n) into out; returns the new count (Python: tuple(sorted(set))). */
static int sort_unique(BClause *cl, int n) {
    for (int i = 1; i < n; i++) { /* insertion sort: a handful of clauses */
        BClause x = cl[i];
        int j = i - 1;
        while (j >= 0 && cmp_bclause(&cl[j], &x) > 0) { cl[j + 1] = cl[j]; j--; }
        cl[j + 1] = x;
    }
    int m = 0;
    for (int i = 0; i < n; i++) {
        if (m && cl[m - 1].p == cl[i].p && cl[m - 1].n == cl[i].n) continue;
        cl[m++] = cl[i];
    }
    return m;
}

/*
 * provenance._shannon, operation for operation (same clause order, same pivot, same sums), so the
 * result is bit-identical to the Python reference: cl is sorted and deduplicated; the pivot is the
 * most frequent fact, the first one met (clauses in order, bits low to high) among equals.
 */
static double shannon(const BClause *cl, int n, const double *pr, int depth) {
    if (n == 0) return 0.0;
    if (n == 1) return conj_prob(cl[0].p, cl[0].n, pr);
    if (n <= 3) {
        double total = 0.0;
        for (int mask = 1; mask < (1 << n); mask++) {
            u64 pm = 0, nm = 0;
            int bits = 0;
            for (int i = 0; i < n; i++) if (mask >> i & 1) { bits++; pm |= cl[i].p; nm |= cl[i].n; }
            if (pm & nm) continue;
            double q = conj_prob(pm, nm, pr);
            total += (bits & 1) ? q : -q;
        }
        return total;
    }
    /* the pivot: the fact in most clauses; among equals the first met (clauses in order, bits low to
       high). Counts per fact as bit-sliced counters (plane j = bit j of every count; n <= 60 < 64). */
    u64 plane[6] = {0, 0, 0, 0, 0, 0};
    for (int i = 0; i < n; i++) {
        u64 carry = cl[i].p | cl[i].n;
        for (int j = 0; j < 6 && carry; j++) { u64 t = plane[j] & carry; plane[j] ^= carry; carry = t; }
    }
    u64 cand = ~0ULL;  /* the facts of the highest count: keep those with the highest bits set */
    for (int j = 5; j >= 0; j--) { u64 c = cand & plane[j]; if (c) cand = c; }
    int v = 0;
    for (int i = 0; i < n; i++) {  /* first met: the earliest clause with one, its lowest */
        u64 m = (cl[i].p | cl[i].n) & cand;
        if (m) { v = __builtin_ctzll(m); break; }
    }
    u64 b = 1ULL << v;
    BClause hi[64], lo[64];
    int nh = 0, nl = 0, hi_true = 0, lo_true = 0;
    for (int i = 0; i < n; i++) {
        if (cl[i].p & b) {
            u64 p2 = cl[i].p & ~b;
            if (!p2 && !cl[i].n) hi_true = 1; else if (!hi_true) { hi[nh].p = p2; hi[nh].n = cl[i].n; nh++; }
        } else if (cl[i].n & b) {
            u64 n2 = cl[i].n & ~b;
            if (!cl[i].p && !n2) lo_true = 1; else if (!lo_true) { lo[nl].p = cl[i].p; lo[nl].n = n2; nl++; }
        } else {
            if (!hi_true) hi[nh++] = cl[i];
            if (!lo_true) lo[nl++] = cl[i];
        }
    }
    double wh = hi_true ? 1.0 : (nh ? shannon(hi, sort_unique(hi, nh), pr, depth + 1) : 0.0);
    double wl = lo_true ? 1.0 : (nl ? shannon(lo, sort_unique(lo, nl), pr, depth + 1) : 0.0);
    return pr[v] * wh + (1.0 - pr[v]) * wl;
}

/* Scratch table fact id -> local number for recover, all -1 between calls (grown on demand). */
static int *rank_of = NULL;
static Py_ssize_t rank_cap = 0;

static int rank_reserve(Py_ssize_t n) {
    if (n <= rank_cap) return 0;
    Py_ssize_t ncap = rank_cap ? rank_cap : 1024;
    while (ncap < n) ncap *= 2;
    int *nr = PyMem_Realloc(rank_of, sizeof(int) * (size_t)ncap);
    if (!nr) { PyErr_NoMemory(); return -1; }
    for (Py_ssize_t i = rank_cap; i < ncap; i++) nr[i] = -1;
    rank_of = nr;
    rank_cap = ncap;
    return 0;
}

/* recover(probs, t) -> float, or None when there are too many distinct facts for the fast path */
static PyObject *py_recover(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) { PyErr_SetString(PyExc_TypeError, "recover(probs, t)"); return NULL; }
    PyObject *t = args[1], *probs = args[0];
    Py_ssize_t n = PyTuple_GET_SIZE(t);
    if (n == 0) return PyFloat_FromDouble(0.0);
    if (n == 1) {
        PyObject *c = PyTuple_GET_ITEM(t, 0);
        double p = clause_prob(C_POS(c), C_NEG(c), probs);
        if (p < 0 && PyErr_Occurred()) return NULL;
        return PyFloat_FromDouble(p);
    }
    if (n > 60) Py_RETURN_NONE;
    /* facts are numbered by ascending fact id (as provenance.wmc does), so the result depends on the
       tag's value only, not on the iteration order of its sets. One pass over the sets collects the
       literals; their ids, sorted and deduplicated, give the numbering. */
    Py_ssize_t lit_buf[512], *lits = lit_buf, nl = 0, cap = 512;
    Py_ssize_t *ends = NULL, ends_buf[128];  /* ends[2i], ends[2i+1]: end of clause i's positive / negative literals */
    ends = ends_buf;
    PyObject *res = NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *c = PyTuple_GET_ITEM(t, i);
        for (int s = 0; s < 2; s++) {
            PyObject *set = s == 0 ? C_POS(c) : C_NEG(c);
            View W;
            if (view(&W, set) < 0) goto done;
            if (nl + W.n > cap) {
                Py_ssize_t ncap = 2 * (nl + W.n);
                Py_ssize_t *nb = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)ncap);
                if (!nb) { view_done(&W); PyErr_NoMemory(); goto done; }
                memcpy(nb, lits, sizeof(Py_ssize_t) * (size_t)nl);
                if (lits != lit_buf) PyMem_Free(lits);
                lits = nb; cap = ncap;
            }
            memcpy(lits + nl, W.v, sizeof(Py_ssize_t) * (size_t)W.n);
            nl += W.n;
            view_done(&W);
            ends[2 * i + s] = nl;
        }
    }
    Py_ssize_t ids[64];
    double pr[64];
    int nid = 0;
    /* distinct fact ids through a scratch table indexed by fact id (rank_of: -1 = not seen), then
       sorted: the same numbering as sorting the distinct ids, in O(literals) */
    Py_ssize_t nfacts = PyList_GET_SIZE(probs);
    if (rank_reserve(nfacts) < 0) goto done;
    for (Py_ssize_t j = 0; j < nl; j++) {
        Py_ssize_t f = lits[j];
        if (f < 0 || f >= nfacts) { PyErr_SetString(PyExc_IndexError, "recover: fact id"); goto reset; }
        if (rank_of[f] < 0) {
            if (nid == 64) { res = Py_None; Py_INCREF(res); goto reset; }
            rank_of[f] = 0;
            ids[nid++] = f;
        }
    }
    sort_codes(ids, nid);
    for (int j = 0; j < nid; j++) { pr[j] = fact_prob(probs, ids[j]); rank_of[ids[j]] = j; }
    BClause cl[64];
    int m = 0;
    Py_ssize_t at = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        u64 pm = 0, nm = 0;
        for (; at < ends[2 * i]; at++) pm |= 1ULL << rank_of[lits[at]];
        for (; at < ends[2 * i + 1]; at++) nm |= 1ULL << rank_of[lits[at]];
        if (pm & nm) continue;
        if (!pm && !nm) { res = PyFloat_FromDouble(1.0); goto reset; }
        cl[m].p = pm; cl[m].n = nm; m++;
    }
    for (int j = 0; j < nid; j++) rank_of[ids[j]] = -1;
    m = sort_unique(cl, m);
    res = PyFloat_FromDouble(shannon(cl, m, pr, 0));
    goto done;
reset:
    for (int j = 0; j < nid; j++) rank_of[ids[j]] = -1;
done:
    if (lits != lit_buf) PyMem_Free(lits);
    return res;
}

/* ------------------------------------------------------------------ deferred products
 *
 * A derivation of a rule in a non-recursive stratum is a tag that finalize merges with the other
 * derivations of the same head tuple and truncates to k: most of the product's clauses are thrown
 * away there. run_rule therefore does not build the last product of a derivation (mult(acc, g), or
 * mult(acc, negate(n)) for a negation, when only comparisons follow) as clause objects: it stores
 * a Deferred(a, b, rid) in the bucket, and finalize computes the product with the clauses as sorted
 * fact-id arrays (MC below), in exactly py_mult's order, with its dedup, stable sort, tie
 * recomputation and truncation, then merges the derivations as before and builds clause objects
 * only for the k clauses it keeps. emit stores a Deferred only when py_mult's product would be
 * non-empty (a derivation with an empty tag is never emitted), so a bucket holds the same keys in
 * the same order as before.
 */

typedef struct {
    PyObject_HEAD
    PyObject *a, *b;  /* the two tags; the product is py_mult(a, b) */
    PyObject *rid;    /* the rule of the derivation (a bucket holds the Deferred itself, not a (tag, rid) pair) */
} Deferred;

static void deferred_dealloc(Deferred *d) {
    Py_XDECREF(d->a);
    Py_XDECREF(d->b);
    Py_XDECREF(d->rid);
    PyObject_Free(d);
}

static PyTypeObject DeferredType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "nsl_engine._topk.Deferred",
    .tp_basicsize = sizeof(Deferred),
    .tp_dealloc = (destructor)deferred_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "a derivation's product, computed by finalize (internal to run_rule / finalize)",
};

static PyObject *deferred_new(PyObject *a, PyObject *b, PyObject *rid) {
    Deferred *d = PyObject_New(Deferred, &DeferredType);
    if (!d) return NULL;
    Py_INCREF(a); d->a = a;
    Py_INCREF(b); d->b = b;
    Py_INCREF(rid); d->rid = rid;
    return (PyObject *)d;
}

/* merge(c1, c2) is not None: the same tests as merge, without building anything. 1 / 0 / -1 error */
static int merge_ok(PyObject *c1, PyObject *c2, PyObject *groups) {
    PyObject *pos1 = C_POS(c1), *neg1 = C_NEG(c1), *g1 = C_G(c1);
    PyObject *pos2 = C_POS(c2), *neg2 = C_NEG(c2), *g2 = C_G(c2);
    if (SZ(pos1) == 0 && SZ(neg1) == 0) return 1;
    if (SZ(pos2) == 0 && SZ(neg2) == 0) return 1;
    int d;
    if (SZ(neg2)) { d = disjoint(pos1, neg2); if (d <= 0) return d; }
    if (SZ(neg1)) { d = disjoint(pos2, neg1); if (d <= 0) return d; }
    if (SZ(g1) && SZ(g2)) {
        /* merge: |g1 | g2| < |g1| + |g2| - shared  <=>  |g1 & g2| > shared */
        Py_ssize_t inter = common_count(g1, g2, NULL);
        if (inter < 0) return -1;
        if (inter) {
            Py_ssize_t shared = common_count(pos1, pos2, groups);
            if (shared < 0) return -1;
            if (inter > shared) return 0;
        }
    }
    return 1;
}

/* py_mult(a, b) is non-empty (a, b non-empty tags). 1 / 0 / -1 */
static int product_nonempty(PyObject *a, PyObject *b, PyObject *groups) {
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(a); i++)
        for (Py_ssize_t j = 0; j < PyTuple_GET_SIZE(b); j++) {
            int r = merge_ok(PyTuple_GET_ITEM(a, i), PyTuple_GET_ITEM(b, j), groups);
            if (r) return r;
        }
    return 0;
}

typedef struct { Py_ssize_t *v; Py_ssize_t n, cap; Py_ssize_t stack[512]; } Arena;

static void arena_init(Arena *a) { a->v = a->stack; a->n = 0; a->cap = 512; }
static void arena_free(Arena *a) { if (a->v != a->stack) PyMem_Free(a->v); }

static int arena_reserve(Arena *a, Py_ssize_t extra) {
    if (a->n + extra <= a->cap) return 0;
    Py_ssize_t ncap = a->cap * 2;
    while (ncap < a->n + extra) ncap *= 2;
    Py_ssize_t *nv = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)ncap);
    if (!nv) { PyErr_NoMemory(); return -1; }
    memcpy(nv, a->v, sizeof(Py_ssize_t) * (size_t)a->n);
    if (a->v != a->stack) PyMem_Free(a->v);
    a->v = nv;
    a->cap = ncap;
    return 0;
}

/* a clause as fact-id arrays: npos sorted positive ids, then nneg sorted negative ids, at off */
typedef struct { Py_ssize_t off, npos, nneg; } Lits;

static int lits_of(Arena *ar, PyObject *c, Lits *out) {
    View P, N;
    if (view(&P, C_POS(c)) < 0) return -1;
    if (view(&N, C_NEG(c)) < 0) { view_done(&P); return -1; }
    int rc = arena_reserve(ar, P.n + N.n);
    if (rc == 0) {
        Py_ssize_t *v = ar->v + ar->n;
        memcpy(v, P.v, sizeof(Py_ssize_t) * (size_t)P.n);
        memcpy(v + P.n, N.v, sizeof(Py_ssize_t) * (size_t)N.n);
        out->off = ar->n; out->npos = P.n; out->nneg = N.n;
        ar->n += P.n + N.n;
    }
    view_done(&P); view_done(&N);
    return rc;
}

/*
 * A clause of a finalize: an existing clause object (kind 0), or a merge of two (kinds 1-3, built
 * only if kept): kind 1 = c2's sets with chain(r1, r2) (c1 has no literals), 2 = c1's sets with
 * chain(r1, r2) (c2 has no literals), 3 = the unions of both.
 */
typedef struct {
    double p;
    PyObject *c, *c1, *c2;  /* borrowed */
    int kind, fresh;         /* fresh: p was recomputed exactly (a new clause object even for kind 0) */
    Lits lits;
    Py_hash_t h;
    long rid;
    Py_ssize_t idx;
} MC;

typedef struct { MC *v; Py_ssize_t n, cap; MC stack[16]; } MCVec;

static void mcv_init(MCVec *m) { m->v = m->stack; m->n = 0; m->cap = 16; }
static void mcv_free(MCVec *m) { if (m->v != m->stack) PyMem_Free(m->v); }

static Py_hash_t lits_hash(const Arena *ar, const Lits *l) {
    Py_uhash_t h = 1469598103934665603ULL ^ (Py_uhash_t)l->npos;
    const Py_ssize_t *v = ar->v + l->off;
    for (Py_ssize_t i = 0; i < l->npos + l->nneg; i++) h = (h ^ (Py_uhash_t)v[i]) * 1099511628211ULL;
    return (Py_hash_t)h;
}

static int lits_equal(const Arena *ar, const Lits *a, const Lits *b) {
    if (a->npos != b->npos || a->nneg != b->nneg) return 0;
    return memcmp(ar->v + a->off, ar->v + b->off, sizeof(Py_ssize_t) * (size_t)(a->npos + a->nneg)) == 0;
}

/* append x unless a clause with the same (pos, neg) is already there (the first is kept). 0 / -1 */
static int mcv_push(MCVec *m, const Arena *ar, MC *x) {
    for (Py_ssize_t i = 0; i < m->n; i++)
        if (m->v[i].h == x->h && lits_equal(ar, &m->v[i].lits, &x->lits)) return 0;
    if (m->n == m->cap) {
        Py_ssize_t ncap = m->cap * 2;
        MC *nv = PyMem_Malloc(sizeof(MC) * (size_t)ncap);
        if (!nv) { PyErr_NoMemory(); return -1; }
        memcpy(nv, m->v, sizeof(MC) * (size_t)m->n);
        if (m->v != m->stack) PyMem_Free(m->v);
        m->v = nv;
        m->cap = ncap;
    }
    x->idx = m->n;
    m->v[m->n++] = *x;
    return 0;
}

/* stable sort by descending p (the order items_sort's insertion sort gives), done on (p, index)
 * keys, then the MCs moved once into that order */
typedef struct { double p; Py_ssize_t i; } PKey;

static void mcv_sort(MCVec *m) {
    Py_ssize_t n = m->n;
    if (n <= 1) return;
    PKey kbuf[64], *key = kbuf;
    MC vbuf[32], *tmp = vbuf;
    if (n > 64 && !(key = PyMem_Malloc(sizeof(PKey) * (size_t)n))) goto slow;
    if (n > 32 && !(tmp = PyMem_Malloc(sizeof(MC) * (size_t)n))) { if (key != kbuf) PyMem_Free(key); goto slow; }
    for (Py_ssize_t i = 0; i < n; i++) { key[i].p = m->v[i].p; key[i].i = i; }
    int moved = 0;
    for (Py_ssize_t i = 1; i < n; i++) {
        PKey x = key[i];
        Py_ssize_t j = i - 1;
        while (j >= 0 && key[j].p < x.p) { key[j + 1] = key[j]; j--; }
        if (j + 1 != i) moved = 1;
        key[j + 1] = x;
    }
    if (moved) {
        for (Py_ssize_t i = 0; i < n; i++) tmp[i] = m->v[key[i].i];
        memcpy(m->v, tmp, sizeof(MC) * (size_t)n);
    }
    if (key != kbuf) PyMem_Free(key);
    if (tmp != vbuf) PyMem_Free(tmp);
    return;
slow: /* no memory for the keys: the same order by moving the MCs */
    for (Py_ssize_t i = 1; i < n; i++) {
        MC x = m->v[i];
        Py_ssize_t j = i - 1;
        while (j >= 0 && m->v[j].p < x.p) { m->v[j + 1] = m->v[j]; j--; }
        m->v[j + 1] = x;
    }
}

static int cmp_mc_idx(const void *a, const void *b) {
    Py_ssize_t x = ((const MC *)a)->idx, y = ((const MC *)b)->idx;
    return (x > y) - (x < y);
}

/* items_sort_exact on MCs: sort; on a near tie, every p exactly (clause_prob) and sort the original order again */
static void mcv_sort_exact(MCVec *m, const Arena *ar, PyObject *probs) {
    if (m->n <= 1) return;
    mcv_sort(m);
    int tie = 0;
    for (Py_ssize_t i = 1; i < m->n; i++) {
        double prev = m->v[i - 1].p, p = m->v[i].p;
        if (prev - p <= TIE_RTOL * prev) { tie = 1; break; }
    }
    if (!tie) return;
    qsort(m->v, (size_t)m->n, sizeof(MC), cmp_mc_idx);
    for (Py_ssize_t i = 0; i < m->n; i++) {
        MC *x = &m->v[i];
        const Py_ssize_t *v = ar->v + x->lits.off;
        x->p = lits_prob(v, x->lits.npos, v + x->lits.npos, x->lits.nneg, probs);
        x->fresh = 1;
    }
    mcv_sort(m);
}

/* merge(c1, c2) as an MC (literals l1, l2 in the arena). 1 = a clause, 0 = None, -1 = error */
static int mc_merge(Arena *ar, PyObject *c1, const Lits *l1, PyObject *c2, const Lits *l2, PyObject *probs,
                    PyObject *groups, MC *out) {
    out->fresh = 0; out->c = NULL; out->c1 = c1; out->c2 = c2; out->rid = -1;
    if (l1->npos == 0 && l1->nneg == 0) {
        out->p = C_P(c2); out->lits = *l2;
        if (PyTuple_GET_SIZE(C_R(c1)) == 0) { out->kind = 0; out->c = c2; } else out->kind = 1;
        out->h = lits_hash(ar, &out->lits);
        return 1;
    }
    if (l2->npos == 0 && l2->nneg == 0) {
        out->p = C_P(c1); out->lits = *l1;
        if (PyTuple_GET_SIZE(C_R(c2)) == 0) { out->kind = 0; out->c = c1; } else out->kind = 2;
        out->h = lits_hash(ar, &out->lits);
        return 1;
    }
    int ok = merge_ok(c1, c2, groups);
    if (ok <= 0) return ok;
    Py_ssize_t tot = l1->npos + l1->nneg + l2->npos + l2->nneg;
    if (arena_reserve(ar, tot) < 0) return -1;
    const Py_ssize_t *v1 = ar->v + l1->off, *v2 = ar->v + l2->off;
    Py_ssize_t *o = ar->v + ar->n;
    int cp = 0, cn = 0;
    Py_ssize_t np = union_sorted(v1, l1->npos, v2, l2->npos, o, &cp);
    Py_ssize_t nn = union_sorted(v1 + l1->npos, l1->nneg, v2 + l2->npos, l2->nneg, o + np, &cn);
    out->kind = 3;
    out->lits.off = ar->n; out->lits.npos = np; out->lits.nneg = nn;
    ar->n += np + nn;
    /* merge: p1 * p2 when the positive and the negative literals are disjoint, else clause_prob */
    out->p = (!cp && !cn) ? C_P(c1) * C_P(c2) : lits_prob(o, np, o + np, nn, probs);
    out->h = lits_hash(ar, &out->lits);
    return 1;
}

/* py_mult(a, b) as MCs into out (empty first): the same clauses in the same order */
static int mc_product(Arena *ar, PyObject *a, PyObject *b, Py_ssize_t k, PyObject *probs, PyObject *groups,
                      MCVec *out) {
    Py_ssize_t na = PyTuple_GET_SIZE(a), nb = PyTuple_GET_SIZE(b);
    Lits la[64], lb[64], *pa = la, *pb = lb;
    int rc = -1;
    if (na > 64 || nb > 64) {
        pa = PyMem_Malloc(sizeof(Lits) * (size_t)(na + nb));
        if (!pa) { PyErr_NoMemory(); return -1; }
        pb = pa + na;
    }
    for (Py_ssize_t i = 0; i < na; i++) if (lits_of(ar, PyTuple_GET_ITEM(a, i), &pa[i]) < 0) goto done;
    for (Py_ssize_t j = 0; j < nb; j++) if (lits_of(ar, PyTuple_GET_ITEM(b, j), &pb[j]) < 0) goto done;
    for (Py_ssize_t i = 0; i < na; i++)
        for (Py_ssize_t j = 0; j < nb; j++) {
            MC x;
            int r = mc_merge(ar, PyTuple_GET_ITEM(a, i), &pa[i], PyTuple_GET_ITEM(b, j), &pb[j], probs, groups, &x);
            if (r < 0) goto done;
            if (r && mcv_push(out, ar, &x) < 0) goto done;
        }
    if (!(na == 1 && nb == 1)) {
        mcv_sort_exact(out, ar, probs);
        if (out->n > k) out->n = k;
    }
    rc = 0;
done:
    if (pa != la) PyMem_Free(pa);
    return rc;
}

/* the clause object of an MC; rid >= 0: with (rid, chain) as its chain. New reference. */
static PyObject *mc_clause(const MC *x, PyObject *rid) {
    if (x->kind == 0 && !x->fresh && !rid) { Py_INCREF(x->c); return x->c; }
    PyObject *pos, *neg, *g, *ch;
    if (x->kind == 0) {
        pos = C_POS(x->c); neg = C_NEG(x->c); g = C_G(x->c); ch = C_R(x->c);
        Py_INCREF(pos); Py_INCREF(neg); Py_INCREF(g); Py_INCREF(ch);
    } else {
        PyObject *c1 = x->c1, *c2 = x->c2;
        ch = chain(C_R(c1), C_R(c2));
        if (!ch) return NULL;
        if (x->kind != 3) {
            PyObject *c = x->kind == 1 ? c2 : c1;
            pos = C_POS(c); neg = C_NEG(c); g = C_G(c);
            Py_INCREF(pos); Py_INCREF(neg); Py_INCREF(g);
        } else {
            PyObject *g1 = C_G(c1), *g2 = C_G(c2);
            pos = set_union(C_POS(c1), C_POS(c2));
            neg = pos ? set_union(C_NEG(c1), C_NEG(c2)) : NULL;
            g = NULL;
            if (neg) {
                g = set_union(g1, g2);
            }
            if (!g) { Py_XDECREF(pos); Py_XDECREF(neg); Py_DECREF(ch); return NULL; }
        }
    }
    if (rid) {
        PyObject *nch = PyTuple_Pack(2, rid, ch);
        Py_DECREF(ch);
        ch = nch;
    }
    PyObject *res = ch ? make_clause(x->p, pos, neg, g, ch) : NULL;
    Py_XDECREF(ch); Py_DECREF(pos); Py_DECREF(neg); Py_DECREF(g);
    return res;
}

/* one derivation's clauses (a tag or a Deferred) into out, each with rid; dedup against what is there */
static int mc_push_derivation(Arena *ar, PyObject *t, long rid, Py_ssize_t k, PyObject *probs, PyObject *groups,
                              MCVec *out) {
    if (Py_TYPE(t) == &DeferredType) {
        MCVec tmp;
        mcv_init(&tmp);
        int rc = mc_product(ar, ((Deferred *)t)->a, ((Deferred *)t)->b, k, probs, groups, &tmp);
        for (Py_ssize_t i = 0; i < tmp.n && rc == 0; i++) {
            MC x = tmp.v[i];
            x.rid = rid;
            rc = mcv_push(out, ar, &x);
        }
        mcv_free(&tmp);
        return rc;
    }
    for (Py_ssize_t q = 0; q < PyTuple_GET_SIZE(t); q++) {
        PyObject *c = PyTuple_GET_ITEM(t, q);
        MC x;
        x.c = c; x.c1 = x.c2 = NULL; x.kind = 0; x.fresh = 0; x.rid = rid; x.p = C_P(c);
        if (lits_of(ar, c, &x.lits) < 0) return -1;
        x.h = lits_hash(ar, &x.lits);
        if (mcv_push(out, ar, &x) < 0) return -1;
    }
    return 0;
}

/* with_rule(py_mult(d.a, d.b), rid) (rid NULL: the product itself), built from the product's MCs:
 * each kept clause is built once, with its rule already attached */
static PyObject *deferred_tag(Deferred *d, PyObject *kobj, PyObject *rid, PyObject *probs, PyObject *groups) {
    Py_ssize_t k = PyLong_AsSsize_t(kobj);
    if (k < 1) { if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "k >= 1"); return NULL; }
    Arena ar;
    MCVec m;
    arena_init(&ar);
    mcv_init(&m);
    PyObject *res = NULL;
    if (mc_product(&ar, d->a, d->b, k, probs, groups, &m) < 0) goto done;
    if (rid && m.n == 1 && m.v[0].lits.npos == 0 && m.v[0].lits.nneg == 0) {
        /* with_rule of one fact-free clause: a Certain */
        PyObject *c = mc_clause(&m.v[0], rid);
        PyObject *one = c ? make_clause(1.0, EMPTY, EMPTY, EMPTY, C_R(c)) : NULL;
        Py_XDECREF(c);
        PyObject *inner = one ? PyTuple_Pack(1, one) : NULL;
        Py_XDECREF(one);
        if (inner) res = PyObject_CallOneArg((PyObject *)CERTAIN, inner);
        Py_XDECREF(inner);
        goto done;
    }
    res = PyTuple_New(m.n);
    for (Py_ssize_t i = 0; res && i < m.n; i++) {
        PyObject *c = mc_clause(&m.v[i], rid);
        if (!c) { Py_CLEAR(res); break; }
        PyTuple_SET_ITEM(res, i, c);
    }
done:
    mcv_free(&m);
    arena_free(&ar);
    return res;
}

/*
 * finalize(k, probs, groups, buckets): a non-recursive stratum's derivations, in place. Each value
 * is a (tag, rid) pair or a Deferred (one derivation) or a list of them. It
 * becomes the merged tag, exactly as runtime._run_flat does in Python (with_rule for one
 * derivation, add_many_rules for several).
 */
static PyObject *py_finalize(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyDict_Check(args[3])) { PyErr_SetString(PyExc_TypeError, "finalize(k, probs, groups, buckets)"); return NULL; }
    PyObject *probs = args[1], *groups = args[2], *buckets = args[3];
    Py_ssize_t k = PyLong_AsSsize_t(args[0]);
    if (k < 1) { if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "finalize: k >= 1"); return NULL; }
    PyObject *items = PyDict_Items(buckets);
    if (!items) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(items);
    Arena ar;
    arena_init(&ar);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *kv = PyList_GET_ITEM(items, i);
        PyObject *key = PyTuple_GET_ITEM(kv, 0), *val = PyTuple_GET_ITEM(kv, 1);
        PyObject *tag = NULL;
        if (PyList_CheckExact(val)) {
            MCVec m;
            mcv_init(&m);
            ar.n = 0;
            Py_ssize_t nd = PyList_GET_SIZE(val);
            int rc = 0;
            for (Py_ssize_t j = 0; j < nd && rc == 0; j++) {
                PyObject *e = PyList_GET_ITEM(val, j);  /* a (tag, rid) pair or a Deferred */
                int dfr = Py_TYPE(e) == &DeferredType;
                long rid = PyLong_AsLong(dfr ? ((Deferred *)e)->rid : PyTuple_GET_ITEM(e, 1));
                if (rid == -1 && PyErr_Occurred()) rc = -1;
                else rc = mc_push_derivation(&ar, dfr ? e : PyTuple_GET_ITEM(e, 0), rid, k, probs, groups, &m);
            }
            if (rc == 0) {
                /* add_many_rules: stable sort (exact on a near tie), the first k, rule attached */
                mcv_sort_exact(&m, &ar, probs);
                Py_ssize_t keep = m.n < k ? m.n : k;
                tag = PyTuple_New(keep);
                for (Py_ssize_t q = 0; tag && q < keep; q++) {
                    PyObject *rid = m.v[q].rid >= 0 ? cached_int(m.v[q].rid) : NULL;
                    PyObject *c = (m.v[q].rid < 0 || rid) ? mc_clause(&m.v[q], rid) : NULL;
                    Py_XDECREF(rid);
                    if (!c) { Py_CLEAR(tag); break; }
                    PyTuple_SET_ITEM(tag, q, c);
                }
            }
            mcv_free(&m);
        } else {
            int dfr = Py_TYPE(val) == &DeferredType;
            PyObject *t = dfr ? val : PyTuple_GET_ITEM(val, 0);
            PyObject *rid = dfr ? ((Deferred *)val)->rid : PyTuple_GET_ITEM(val, 1);
            long r = PyLong_AsLong(rid);
            if (r == -1 && PyErr_Occurred()) tag = NULL;
            else if (Py_TYPE(t) == &DeferredType) tag = deferred_tag((Deferred *)t, args[0], r < 0 ? NULL : rid, probs, groups);
            else if (r < 0) { tag = t; Py_INCREF(tag); }
            else tag = with_rule_impl(t, rid);
        }
        if (!tag || PyDict_SetItem(buckets, key, tag) < 0) {
            Py_XDECREF(tag); Py_DECREF(items); arena_free(&ar); return NULL;
        }
        Py_DECREF(tag);
    }
    Py_DECREF(items);
    arena_free(&ar);
    Py_RETURN_NONE;
}

/*
 * ingest(probs, groups, group_ids, one, facts, name, fact_rel, fact_values[, as_dict]) -> [(values, tag)]:
 * TopKProofsProvenance.ingest; facts are (relation, values, prob, group) tuples. as_dict: a dict
 * {values: tag} instead when no tuple repeats (what dict(pairs) would be; else still the pairs).
 */
static PyObject *py_ingest(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 8 && nargs != 9) { PyErr_SetString(PyExc_TypeError, "ingest(probs, groups, group_ids, one, facts, name, fact_rel, fact_values[, as_dict])"); return NULL; }
    PyObject *probs = args[0], *groups = args[1], *group_ids = args[2], *one = args[3];
    PyObject *facts = args[4], *name = args[5], *fact_rel = args[6], *fact_values = args[7];
    /* mode 0: the list of pairs; 1: a dict (while every tuple is new); 2: pairs appended (a tuple repeated) */
    int mode = nargs == 9 ? PyObject_IsTrue(args[8]) : 0;
    if (mode < 0) return NULL;
    PyObject *seq = PySequence_Fast(facts, "facts must be a sequence");
    if (!seq) return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyObject **fs = PySequence_Fast_ITEMS(seq);
    PyObject *out = mode ? PyDict_New() : PyList_New(n);
    if (!out) { Py_DECREF(seq); return NULL; }
    /* the facts of one exclusive set are usually consecutive: they share one frozenset({gid})
       (immutable, so sharing is invisible) */
    PyObject *last_gid = NULL, *last_g = NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = fs[i];
        PyObject *values = PySequence_GetItem(f, 1);
        PyObject *prob = values ? PySequence_GetItem(f, 2) : NULL;
        PyObject *group = prob ? PySequence_GetItem(f, 3) : NULL;
        PyObject *tag = NULL, *item = NULL;
        if (!group) goto err;
        if (prob == Py_None) {
            tag = one; Py_INCREF(tag);
        } else {
            double p;
            if (PyBool_Check(prob)) p = prob == Py_True ? 1.0 : 0.0;
            else { p = PyFloat_AsDouble(prob); if (p == -1.0 && PyErr_Occurred()) goto err; }
            Py_ssize_t fid = PyList_GET_SIZE(probs);
            PyObject *pf;
            if (PyFloat_CheckExact(prob)) { pf = prob; Py_INCREF(pf); } else pf = PyFloat_FromDouble(p);
            if (!pf || PyList_Append(probs, pf) < 0) { Py_XDECREF(pf); goto err; }
            PyObject *pos = ids_new(&fid, 1);
            if (!pos) { Py_DECREF(pf); goto err; }
            PyObject *g;
            PyObject *gid;
            if (group == Py_None) {
                gid = PyLong_FromLong(-1);
                g = EMPTY; Py_INCREF(g);
            } else {
                gid = PyDict_GetItemWithError(group_ids, group);
                if (!gid) {
                    if (PyErr_Occurred()) { Py_DECREF(pos); Py_DECREF(pf); goto err; }
                    gid = PyLong_FromSsize_t(PyDict_GET_SIZE(group_ids));
                    if (!gid || PyDict_SetItem(group_ids, group, gid) < 0) { Py_XDECREF(gid); Py_DECREF(pos); Py_DECREF(pf); goto err; }
                } else {
                    Py_INCREF(gid);
                }
                if (gid == last_gid) {
                    g = last_g; Py_INCREF(g);
                } else {
                    Py_ssize_t gv = PyLong_AsSsize_t(gid);
                    g = gv >= 0 ? ids_new(&gv, 1) : NULL;
                    if (!g) {
                        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "ingest: group ids must be non-negative ints");
                        Py_DECREF(gid); Py_DECREF(pos); Py_DECREF(pf); goto err;
                    }
                    Py_XDECREF(last_gid); Py_XDECREF(last_g);
                    last_gid = gid; Py_INCREF(last_gid);
                    last_g = g; Py_INCREF(last_g);
                }
            }
            if (!gid || PyList_Append(groups, gid) < 0) { Py_XDECREF(gid); Py_DECREF(g); Py_DECREF(pos); Py_DECREF(pf); goto err; }
            Py_DECREF(gid);
            PyObject *clause = PyTuple_New(5);
            if (!clause) { Py_DECREF(g); Py_DECREF(pos); Py_DECREF(pf); goto err; }
            PyTuple_SET_ITEM(clause, 0, pf);
            PyTuple_SET_ITEM(clause, 1, pos);
            Py_INCREF(EMPTY); PyTuple_SET_ITEM(clause, 2, EMPTY);
            PyTuple_SET_ITEM(clause, 3, g);
            Py_INCREF(EMPTY_TUPLE); PyTuple_SET_ITEM(clause, 4, EMPTY_TUPLE);
            tag = PyTuple_Pack(1, clause);
            Py_DECREF(clause);
            if (!tag) goto err;
            if (PyList_Append(fact_rel, name) < 0 || PyList_Append(fact_values, values) < 0) goto err;
        }
        if (mode == 1) {
            Py_ssize_t before = PyDict_GET_SIZE(out);
            if (!PyDict_SetDefault(out, values, tag)) goto err;
            if (PyDict_GET_SIZE(out) == before) {
                /* a repeated tuple: the caller merges the tags, so return all (values, tag) pairs in
                   order (the dict holds the ones before, all distinct, in order) */
                PyObject *lst = PyList_New(0);
                if (!lst) goto err;
                Py_ssize_t dpos = 0;
                PyObject *dk, *dv;
                while (PyDict_Next(out, &dpos, &dk, &dv)) {
                    PyObject *pr = PyTuple_Pack(2, dk, dv);
                    if (!pr || PyList_Append(lst, pr) < 0) { Py_XDECREF(pr); Py_DECREF(lst); goto err; }
                    Py_DECREF(pr);
                }
                Py_DECREF(out);
                out = lst;
                mode = 2;
            }
        }
        if (mode != 1) {
            item = PyTuple_Pack(2, values, tag);
            if (!item) goto err;
            if (mode == 0) PyList_SET_ITEM(out, i, item);
            else {
                int r = PyList_Append(out, item);
                Py_DECREF(item);
                if (r < 0) goto err;
            }
        }
        Py_DECREF(values); Py_DECREF(prob); Py_DECREF(group); Py_DECREF(tag);
        continue;
    err:
        Py_XDECREF(values); Py_XDECREF(prob); Py_XDECREF(group); Py_XDECREF(tag);
        Py_DECREF(out); Py_DECREF(seq);
        Py_XDECREF(last_gid); Py_XDECREF(last_g);
        return NULL;
    }
    Py_DECREF(seq);
    Py_XDECREF(last_gid); Py_XDECREF(last_g);
    return out;
}

/*
 * A message object cls(**dict(zip(names, values))). fast: cls is a plain (non-frozen, no
 * __post_init__) dataclass whose fields are exactly `names`; the instance is then made by
 * object.__new__ and its attributes set in field order, which is all its __init__ would do.
 */
static PyObject *new_message(PyObject *cls, PyObject *names, PyObject *const *values, int fast) {
    if (!fast) return PyObject_Vectorcall(cls, values, 0, names);
    PyTypeObject *tp = (PyTypeObject *)cls;
    PyObject *obj = tp->tp_new(tp, EMPTY_TUPLE, NULL);
    if (!obj) return NULL;
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(names); i++) {
        if (PyObject_GenericSetAttr(obj, PyTuple_GET_ITEM(names, i), values[i]) < 0) { Py_DECREF(obj); return NULL; }
    }
    return obj;
}

/*
 * proofs(tag, fpos, fneg, fact_rel, fact_values, probs, rule_cache, make_rules, proof_cls,
 *        proof_names, fact_cls, fact_names, fast) -> [Proof]: nsl_reasoner.bridge._ProofBuilder.proofs.
 * For each clause (in order) a Proof(prob=, rules=, facts=) with facts = the clause's facts by
 * ascending fact id, each Fact(pred=fact_rel[f], args=list(fact_values[f]), p=probs[f],
 * negated=f in neg) built once and kept in fpos / fneg (lists indexed by fact id, None = not built
 * yet), so one message is shared by every proof using that literal; rules = rule_cache[chain],
 * built once by make_rules(chain) (which stores it in rule_cache).
 */
static PyObject *py_proofs(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 13) { PyErr_SetString(PyExc_TypeError, "proofs(tag, fpos, fneg, fact_rel, fact_values, probs, rule_cache, make_rules, proof_cls, proof_names, fact_cls, fact_names, fast)"); return NULL; }
    PyObject *t = args[0], *fpos = args[1], *fneg = args[2], *frel = args[3], *fvals = args[4], *probs = args[5];
    PyObject *rcache = args[6], *make_rules = args[7], *pcls = args[8], *pnames = args[9];
    PyObject *fcls = args[10], *fnames = args[11];
    int fast = PyObject_IsTrue(args[12]);
    if (fast < 0) return NULL;
    if (!PyTuple_Check(t) || !PyList_CheckExact(fpos) || !PyList_CheckExact(fneg) || !PyList_CheckExact(frel)
        || !PyList_CheckExact(fvals) || !PyList_CheckExact(probs) || !PyDict_CheckExact(rcache)
        || !PyTuple_CheckExact(pnames) || PyTuple_GET_SIZE(pnames) != 3 || !PyTuple_CheckExact(fnames)
        || PyTuple_GET_SIZE(fnames) != 4) {
        PyErr_SetString(PyExc_TypeError, "proofs: bad argument types");
        return NULL;
    }
    Py_ssize_t n = PyTuple_GET_SIZE(t);
    PyObject *out = PyList_New(n);
    if (!out) return NULL;
    Py_ssize_t stack_buf[64];
    Py_ssize_t *codes = stack_buf, cap = 64;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *c = PyTuple_GET_ITEM(t, i);
        PyObject *pos = C_POS(c), *neg = C_NEG(c);
        View P, N;
        if (view(&P, pos) < 0) goto fail;
        if (view(&N, neg) < 0) { view_done(&P); goto fail; }
        Py_ssize_t total = P.n + N.n;
        if (total > cap) {
            Py_ssize_t *nb = PyMem_Malloc(sizeof(Py_ssize_t) * (size_t)total);
            if (!nb) { view_done(&P); view_done(&N); PyErr_NoMemory(); goto fail; }
            if (codes != stack_buf) PyMem_Free(codes);
            codes = nb; cap = total;
        }
        /* codes 2f / 2f + 1 in ascending order: the merge of the two sorted id arrays */
        Py_ssize_t m = 0;
        {
            Py_ssize_t a = 0, b = 0;
            while (a < P.n || b < N.n) {
                if (b >= N.n || (a < P.n && 2 * P.v[a] < 2 * N.v[b] + 1)) codes[m++] = 2 * P.v[a++];
                else codes[m++] = 2 * N.v[b++] + 1;
            }
        }
        view_done(&P); view_done(&N);
        /* sorted(pos | neg), negated = f in neg: a fact in both (never built) appears once, negated */
        Py_ssize_t nf = 0;
        for (Py_ssize_t j = 0; j < m; j++) {
            if (j + 1 < m && (codes[j + 1] >> 1) == (codes[j] >> 1)) continue;
            codes[nf++] = codes[j];
        }
        PyObject *facts = PyList_New(nf);
        if (!facts) goto fail;
        for (Py_ssize_t j = 0; j < nf; j++) {
            Py_ssize_t f = codes[j] >> 1;
            int negated = (int)(codes[j] & 1);
            PyObject *cache = negated ? fneg : fpos;
            if (f < 0 || f >= PyList_GET_SIZE(cache) || f >= PyList_GET_SIZE(frel) || f >= PyList_GET_SIZE(fvals)
                || f >= PyList_GET_SIZE(probs)) {
                Py_DECREF(facts); PyErr_SetString(PyExc_IndexError, "proofs: fact id"); goto fail;
            }
            PyObject *msg = PyList_GET_ITEM(cache, f);
            if (msg == Py_None) {
                PyObject *argl = PySequence_List(PyList_GET_ITEM(fvals, f));
                if (!argl) { Py_DECREF(facts); goto fail; }
                PyObject *fv[4] = {PyList_GET_ITEM(frel, f), argl, PyList_GET_ITEM(probs, f), negated ? Py_True : Py_False};
                msg = new_message(fcls, fnames, fv, fast);
                Py_DECREF(argl);
                if (!msg) { Py_DECREF(facts); goto fail; }
                Py_INCREF(msg);
                PyList_SetItem(cache, f, msg); /* steals one reference, releases the None */
            } else {
                Py_INCREF(msg);
            }
            PyList_SET_ITEM(facts, j, msg);
        }
        PyObject *ch = C_R(c);
        PyObject *rules = PyDict_GetItemWithError(rcache, ch);
        if (rules) {
            Py_INCREF(rules);
        } else {
            if (PyErr_Occurred()) { Py_DECREF(facts); goto fail; }
            rules = PyObject_CallOneArg(make_rules, ch);
            if (!rules) { Py_DECREF(facts); goto fail; }
        }
        PyObject *pv[3] = {PyTuple_GET_ITEM(c, 0), rules, facts};
        PyObject *proof = new_message(pcls, pnames, pv, fast);
        Py_DECREF(rules);
        Py_DECREF(facts);
        if (!proof) goto fail;
        PyList_SET_ITEM(out, i, proof);
    }
    if (codes != stack_buf) PyMem_Free(codes);
    return out;
fail:
    if (codes != stack_buf) PyMem_Free(codes);
    Py_DECREF(out);
    return NULL;
}

/* ------------------------------------------------------------------ rule executor */

/*
 * run_rule(k, probs, groups, spec, S, N, B, one, rid): one rule of a non-recursive stratum under
 * topkproofs, the loop runtime._codegen generates for family "topk" (attach_rule=False), in C:
 * the same iteration order, the same tag operations in the same order, the same bucket updates.
 * spec = (n_slots, steps, head) from runtime._c_spec; S[i] is the i-th atom's source (a dict
 * key -> [(tuple, tag)] for a join; for a scan the relation's dict {tuple: tag}, not changed while
 * the rule runs, or an iterable of (tuple, tag)), N[i] the i-th negated
 * relation's {tuple: tag}; B the head bucket: head tuple -> (tag, rid), a Deferred (see above) or a list of them.
 */
typedef struct {
    PyObject *k, *probs, *groups, *one, *rid, *B;
    PyObject **steps;      /* borrowed step tuples */
    Py_ssize_t nsteps;
    PyObject *head;        /* ((is_slot, v), ...) */
    PyObject **slots;      /* borrowed values */
    PyObject **S, **N;     /* per step: source / negated relation (borrowed) */
    Py_ssize_t last_prod;  /* the last atom / negation step (only comparisons follow it) */
    PyObject *last_h;      /* the last head tuple built and the values it holds (derivations of one */
    PyObject *last_v[8];   /* head tuple often come in a row: the same values give the same tuple) */
} RuleCtx;

/* The value of term i of ((is_slot, slot or constant), ...): a bound slot or the constant. New reference. */
static inline PyObject *term_value(RuleCtx *x, PyObject *terms, Py_ssize_t i) {
    PyObject *term = PyTuple_GET_ITEM(terms, i);
    PyObject *v = PyTuple_GET_ITEM(term, 1);
    PyObject *r = PyTuple_GET_ITEM(term, 0) == Py_True ? x->slots[PyLong_AsSsize_t(v)] : v;
    Py_INCREF(r);
    return r;
}

/* key from ((is_slot, v), ...): a scalar when as_tuple is 0 and there is one part. New reference. */
static PyObject *build_key(RuleCtx *x, PyObject *terms, int as_tuple) {
    Py_ssize_t n = PyTuple_GET_SIZE(terms);
    if (n == 1 && !as_tuple) return term_value(x, terms, 0);
    PyObject *t = PyTuple_New(n);
    if (!t) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) PyTuple_SET_ITEM(t, i, term_value(x, terms, i));
    return t;
}

static int tag_mult(RuleCtx *x, PyObject *acc, PyObject *g, PyObject **out) {
    /* codegen: g if acc is Certain else (acc if g is Certain else mult(acc, g)); acc NULL = no atom yet */
    if (!acc) { Py_INCREF(g); *out = g; return 0; }
    if (Py_TYPE(acc) == CERTAIN) { Py_INCREF(g); *out = g; return 0; }
    if (Py_TYPE(g) == CERTAIN) { Py_INCREF(acc); *out = acc; return 0; }
    PyObject *argv[5] = {x->k, x->probs, x->groups, acc, g};
    *out = py_mult(NULL, argv, 5);
    return *out ? 0 : -1;
}

/* the head tuple of the current binding (new reference); the previous one when it holds the same objects */
static PyObject *head_key(RuleCtx *x) {
    Py_ssize_t n = PyTuple_GET_SIZE(x->head);
    if (n > 8) return build_key(x, x->head, 1);
    PyObject *v[8];
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *term = PyTuple_GET_ITEM(x->head, i), *t1 = PyTuple_GET_ITEM(term, 1);
        v[i] = PyTuple_GET_ITEM(term, 0) == Py_True ? x->slots[PyLong_AsSsize_t(t1)] : t1;
    }
    if (x->last_h) {
        Py_ssize_t i = 0;
        while (i < n && v[i] == x->last_v[i]) i++;
        if (i == n) { Py_INCREF(x->last_h); return x->last_h; }
    }
    PyObject *h = PyTuple_New(n);
    if (!h) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) { Py_INCREF(v[i]); PyTuple_SET_ITEM(h, i, v[i]); x->last_v[i] = v[i]; }
    Py_XDECREF(x->last_h);
    Py_INCREF(h);
    x->last_h = h;  /* keeps the values alive: last_v stays valid */
    return h;
}

static int emit(RuleCtx *x, PyObject *acc) {
    PyObject *tag = acc ? acc : x->one;
    int dfr = Py_TYPE(tag) == &DeferredType;
    if (dfr) { /* `if not tag` for the product it stands for */
        Deferred *d = (Deferred *)tag;
        if (PyTuple_GET_SIZE(d->a) == 0 || PyTuple_GET_SIZE(d->b) == 0) return 0;
        int ne = product_nonempty(d->a, d->b, x->groups);
        if (ne <= 0) return ne;
    } else if (PyTuple_GET_SIZE(tag) == 0) return 0;
    PyObject *h = head_key(x);
    if (!h) return -1;
    PyObject *pair = dfr ? (Py_INCREF(tag), tag) : PyTuple_Pack(2, tag, x->rid);
    if (!pair) { Py_DECREF(h); return -1; }
    PyObject *o = PyDict_GetItemWithError(x->B, h);
    int rc;
    if (!o) {
        rc = PyErr_Occurred() ? -1 : PyDict_SetItem(x->B, h, pair);
    } else if (PyList_CheckExact(o)) {
        rc = PyList_Append(o, pair);
    } else {
        PyObject *lst = PyList_New(2);
        if (!lst) { rc = -1; }
        else {
            Py_INCREF(o);
            PyList_SET_ITEM(lst, 0, o);
            Py_INCREF(pair);
            PyList_SET_ITEM(lst, 1, pair);
            rc = PyDict_SetItem(x->B, h, lst);
            Py_DECREF(lst);
        }
    }
    Py_DECREF(pair);
    Py_DECREF(h);
    return rc;
}

static int run_step(RuleCtx *x, Py_ssize_t si, PyObject *acc);

/* one (tuple t, tag g) item of atom step si (borrowed) */
static int atom_item(RuleCtx *x, Py_ssize_t si, PyObject *step, PyObject *t, PyObject *g, PyObject *acc) {
    PyObject *eqs = PyTuple_GET_ITEM(step, 3), *loads = PyTuple_GET_ITEM(step, 4);
    for (Py_ssize_t e = 0; e < PyTuple_GET_SIZE(eqs); e++) {
        PyObject *pr = PyTuple_GET_ITEM(eqs, e);
        /* `t[a] != t[b]` exactly (no identity shortcut: nan != nan) */
        PyObject *ne = PyObject_RichCompare(PyTuple_GET_ITEM(t, PyLong_AsSsize_t(PyTuple_GET_ITEM(pr, 0))),
                                            PyTuple_GET_ITEM(t, PyLong_AsSsize_t(PyTuple_GET_ITEM(pr, 1))), Py_NE);
        if (!ne) return -1;
        int differ = PyObject_IsTrue(ne);
        Py_DECREF(ne);
        if (differ < 0) return -1;
        if (differ) return 0;
    }
    for (Py_ssize_t l = 0; l < PyTuple_GET_SIZE(loads); l++) {
        PyObject *ld = PyTuple_GET_ITEM(loads, l);
        x->slots[PyLong_AsSsize_t(PyTuple_GET_ITEM(ld, 0))] = PyTuple_GET_ITEM(t, PyLong_AsSsize_t(PyTuple_GET_ITEM(ld, 1)));
    }
    PyObject *na;
    if (si == x->last_prod && acc && Py_TYPE(acc) != CERTAIN && Py_TYPE(g) != CERTAIN) {
        /* the derivation's last product: left to finalize (emit drops it when it is empty) */
        na = deferred_new(acc, g, x->rid);
        if (!na) return -1;
    } else if (tag_mult(x, acc, g, &na) < 0) return -1;
    int rc = run_step(x, si + 1, na);
    Py_DECREF(na);
    return rc;
}

static int run_step(RuleCtx *x, Py_ssize_t si, PyObject *acc) {
    if (si == x->nsteps) return emit(x, acc);
    PyObject *step = x->steps[si];
    long kind = PyLong_AsLong(PyTuple_GET_ITEM(step, 0));
    if (kind == 2) { /* comparison: `if not (a op b): continue` */
        PyObject *a = term_value(x, step, 2), *b = term_value(x, step, 3);
        int ok = PyObject_RichCompareBool(a, b, (int)PyLong_AsLong(PyTuple_GET_ITEM(step, 1)));
        Py_DECREF(a); Py_DECREF(b);
        if (ok < 0) return -1;
        return ok ? run_step(x, si + 1, acc) : 0;
    }
    if (kind == 1) { /* negation */
        PyObject *key = build_key(x, PyTuple_GET_ITEM(step, 1), 1);
        if (!key) return -1;
        PyObject *n = PyDict_GetItemWithError(x->N[si], key);
        Py_DECREF(key);
        if (!n) {
            if (PyErr_Occurred()) return -1;
            return run_step(x, si + 1, acc ? acc : x->one);
        }
        PyObject *base = acc ? acc : x->one, *na;
        if (si == x->last_prod) {
            /* minus = mult(base, negate(n)); the product is left to finalize, as in atom_item */
            PyObject *nargv[4] = {x->k, x->probs, x->groups, n};
            PyObject *nb = py_negate(NULL, nargv, 4);
            if (!nb) return -1;
            na = deferred_new(base, nb, x->rid);
            Py_DECREF(nb);
            if (!na) return -1;
        } else {
            PyObject *argv[5] = {x->k, x->probs, x->groups, base, n};
            na = py_minus(NULL, argv, 5);
            if (!na) return -1;
        }
        int rc = run_step(x, si + 1, na);
        Py_DECREF(na);
        return rc;
    }
    PyObject *src = x->S[si];
    if (PyTuple_GET_ITEM(step, 1) == Py_True) { /* join: S[i].get(key, ()) */
        PyObject *key = build_key(x, PyTuple_GET_ITEM(step, 2), 0);
        if (!key) return -1;
        PyObject *lst = PyDict_GetItemWithError(src, key);
        Py_DECREF(key);
        if (!lst) return PyErr_Occurred() ? -1 : 0;
        Py_INCREF(lst);
        int rc = 0;
        for (Py_ssize_t i = 0; i < PyList_GET_SIZE(lst) && rc == 0; i++) {
            PyObject *item = PyList_GET_ITEM(lst, i);
            rc = atom_item(x, si, step, PyTuple_GET_ITEM(item, 0), PyTuple_GET_ITEM(item, 1), acc);
        }
        Py_DECREF(lst);
        return rc;
    }
    int rc = 0;
    if (PyDict_CheckExact(src)) { /* a scan of a finished relation {tuple: tag}, in its order */
        Py_ssize_t pos = 0;
        PyObject *t, *g;
        while (rc == 0 && PyDict_Next(src, &pos, &t, &g)) rc = atom_item(x, si, step, t, g, acc);
        return rc;
    }
    PyObject *it = PyObject_GetIter(src);
    if (!it) return -1;
    PyObject *item;
    while (rc == 0 && (item = PyIter_Next(it)) != NULL) {
        rc = atom_item(x, si, step, PyTuple_GET_ITEM(item, 0), PyTuple_GET_ITEM(item, 1), acc);
        Py_DECREF(item);
    }
    Py_DECREF(it);
    if (rc == 0 && PyErr_Occurred()) rc = -1;
    return rc;
}

static PyObject *py_run_rule(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 9) { PyErr_SetString(PyExc_TypeError, "run_rule(k, probs, groups, spec, S, N, B, one, rid)"); return NULL; }
    PyObject *spec = args[3], *S = args[4], *N = args[5];
    if (!PyTuple_CheckExact(spec) || PyTuple_GET_SIZE(spec) != 3 || !PyList_CheckExact(S) || !PyList_CheckExact(N)
        || !PyDict_CheckExact(args[6])) {
        PyErr_SetString(PyExc_TypeError, "run_rule: bad arguments");
        return NULL;
    }
    RuleCtx x;
    x.k = args[0]; x.probs = args[1]; x.groups = args[2]; x.B = args[6]; x.one = args[7]; x.rid = args[8];
    Py_ssize_t nslots = PyLong_AsSsize_t(PyTuple_GET_ITEM(spec, 0));
    PyObject *steps = PyTuple_GET_ITEM(spec, 1);
    x.head = PyTuple_GET_ITEM(spec, 2);
    x.nsteps = PyTuple_GET_SIZE(steps);
    x.steps = &PyTuple_GET_ITEM(steps, 0);
    PyObject **mem = PyMem_Calloc((size_t)(nslots + 2 * x.nsteps + 1), sizeof(PyObject *));
    if (!mem) return PyErr_NoMemory();
    x.slots = mem;
    x.S = mem + nslots;
    x.N = x.S + x.nsteps;
    Py_ssize_t ai = 0, ni = 0;
    x.last_prod = -1;
    for (Py_ssize_t i = 0; i < x.nsteps; i++) {
        PyObject *st = x.steps[i];
        long kind = PyLong_AsLong(PyTuple_GET_ITEM(st, 0));
        if (kind == 2) {
            if (PyTuple_GET_SIZE(st) != 4) { PyMem_Free(mem); PyErr_SetString(PyExc_ValueError, "run_rule: comparison"); return NULL; }
            continue;
        }
        x.last_prod = i;
        if (kind == 0) {
            if (ai >= PyList_GET_SIZE(S)) { PyMem_Free(mem); PyErr_SetString(PyExc_ValueError, "run_rule: sources"); return NULL; }
            x.S[i] = PyList_GET_ITEM(S, ai++);
            if (PyTuple_GET_ITEM(st, 1) == Py_True && !PyDict_CheckExact(x.S[i])) {
                PyMem_Free(mem); PyErr_SetString(PyExc_TypeError, "run_rule: a join source must be a dict"); return NULL;
            }
        } else {
            if (kind != 1 || ni >= PyList_GET_SIZE(N) || !PyDict_CheckExact(PyList_GET_ITEM(N, ni))) {
                PyMem_Free(mem); PyErr_SetString(PyExc_ValueError, "run_rule: negations"); return NULL;
            }
            x.N[i] = PyList_GET_ITEM(N, ni++);
        }
    }
    x.last_h = NULL;
    int rc = run_step(&x, 0, NULL);
    Py_XDECREF(x.last_h);
    PyMem_Free(mem);
    if (rc < 0) return NULL;
    Py_RETURN_NONE;
}

/* init(certain_type, empty_frozenset): provenance.Certain (the type of certain tags); the clauses
 * built here use the module's own empty IdSet, equal to the empty frozenset. */
static PyObject *py_init(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2 || !PyType_Check(args[0]) || !PyFrozenSet_CheckExact(args[1])) {
        PyErr_SetString(PyExc_TypeError, "init(Certain, EMPTY)");
        return NULL;
    }
    Py_XDECREF(CERTAIN);
    CERTAIN = (PyTypeObject *)args[0];
    Py_INCREF(CERTAIN);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"init", (PyCFunction)(void (*)(void))py_init, METH_FASTCALL, "init(Certain, EMPTY)"},
    {"mult", (PyCFunction)(void (*)(void))py_mult, METH_FASTCALL, "mult(k, probs, groups, a, b)"},
    {"add", (PyCFunction)(void (*)(void))py_add, METH_FASTCALL, "add(k, probs, a, b)"},
    {"add_many_rules", (PyCFunction)(void (*)(void))py_add_many_rules, METH_FASTCALL, "add_many_rules(k, probs, tags, rids)"},
    {"with_rule", (PyCFunction)(void (*)(void))py_with_rule, METH_FASTCALL, "with_rule(t, rid)"},
    {"negate", (PyCFunction)(void (*)(void))py_negate, METH_FASTCALL, "negate(k, probs, groups, t)"},
    {"proofs", (PyCFunction)(void (*)(void))py_proofs, METH_FASTCALL, "proofs(tag, fpos, fneg, fact_rel, fact_values, probs, rule_cache, make_rules, proof_cls, proof_names, fact_cls, fact_names, fast)"},
    {"run_rule", (PyCFunction)(void (*)(void))py_run_rule, METH_FASTCALL, "run_rule(k, probs, groups, spec, S, N, B, one, rid)"},
    {"minus", (PyCFunction)(void (*)(void))py_minus, METH_FASTCALL, "minus(k, probs, groups, a, b)"},
    {"recover", (PyCFunction)(void (*)(void))py_recover, METH_FASTCALL, "recover(probs, t)"},
    {"finalize", (PyCFunction)(void (*)(void))py_finalize, METH_FASTCALL, "finalize(k, probs, groups, buckets)"},
    {"ingest", (PyCFunction)(void (*)(void))py_ingest, METH_FASTCALL, "ingest(probs, groups, group_ids, one, facts, name, fact_rel, fact_values[, as_dict])"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_topk", "C accelerator of the topkproofs provenance", -1, methods};

PyMODINIT_FUNC PyInit__topk(void) {
    EMPTY_TUPLE = PyTuple_New(0);
    if (!EMPTY_TUPLE) return NULL;
    if (PyType_Ready(&DeferredType) < 0 || PyType_Ready(&IdSetType) < 0) return NULL;
    EMPTY_IDS = ids_new(NULL, 0);
    if (!EMPTY_IDS) return NULL;
    EMPTY = EMPTY_IDS;
    Py_INCREF(EMPTY);
    /* the IdSet hash is frozenset's only where this interpreter's frozenset_hash is the one copied above */
    {
        Py_ssize_t probe[4][5] = {{0}, {3, 0, 0, 0, 0}, {1, 2, 0, 0, 0}, {0, 7, 4096, 99991, 123456789}};
        Py_ssize_t lens[4] = {0, 1, 2, 5};
        HASH_COMPATIBLE = 1;
        for (int i = 0; i < 4 && HASH_COMPATIBLE; i++) {
            PyObject *l = PyList_New(0);
            for (Py_ssize_t j = 0; l && j < lens[i]; j++) {
                PyObject *v = PyLong_FromSsize_t(probe[i][j]);
                if (!v || PyList_Append(l, v) < 0) { Py_XDECREF(v); Py_CLEAR(l); }
                else Py_DECREF(v);
            }
            PyObject *f = l ? PyFrozenSet_New(l) : NULL;
            Py_XDECREF(l);
            if (!f) return NULL;
            Py_hash_t h = PyObject_Hash(f);
            Py_DECREF(f);
            if (h == -1) return NULL;
            if (h != ids_hash_of(probe[i], lens[i])) HASH_COMPATIBLE = 0;
        }
    }
    PyObject *m = PyModule_Create(&moduledef);
    if (!m) return NULL;
    Py_INCREF(&IdSetType);
    if (PyModule_AddObject(m, "ids", (PyObject *)&IdSetType) < 0) { Py_DECREF(&IdSetType); Py_DECREF(m); return NULL; }
    /* which _topk.c this was built from: provenance.py refuses a module whose source has changed since */
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", NSL_TOPK_SOURCE_SHA256) < 0) { Py_DECREF(m); return NULL; }
    return m;
}
