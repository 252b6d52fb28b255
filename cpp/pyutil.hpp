// Small CPython helpers for the per-step mirrors (interned names, setattr of new values).
#pragma once
#include <nanobind/nanobind.h>

#include <stdexcept>
#include <string>

namespace hp::py {

namespace nb = nanobind;

// an interned attribute name, created once per process
inline PyObject* name(const char* s) {
  PyObject* o = PyUnicode_InternFromString(s);
  if (!o) throw nb::python_error();
  return o;  // immortal for our purposes (kept for the process lifetime)
}

// obj.<name> = value (steals the new reference `value`)
inline void set(PyObject* obj, PyObject* attr, PyObject* value) {
  if (!value) throw nb::python_error();
  const int rc = PyObject_SetAttr(obj, attr, value);
  Py_DECREF(value);
  if (rc != 0) throw nb::python_error();
}
inline void set_float(PyObject* obj, PyObject* attr, double v) { set(obj, attr, PyFloat_FromDouble(v)); }
inline void set_long(PyObject* obj, PyObject* attr, long v) { set(obj, attr, PyLong_FromLong(v)); }
inline void set_bool(PyObject* obj, PyObject* attr, bool v) {
  PyObject* b = v ? Py_True : Py_False;
  Py_INCREF(b);
  set(obj, attr, b);
}
inline void set_obj(PyObject* obj, PyObject* attr, PyObject* v) {
  Py_INCREF(v);
  set(obj, attr, v);
}
// a new reference to obj.<name>
inline nb::object get(PyObject* obj, PyObject* attr) {
  PyObject* v = PyObject_GetAttr(obj, attr);
  if (!v) throw nb::python_error();
  return nb::steal(v);
}
inline long get_long(PyObject* obj, PyObject* attr) {
  nb::object v = get(obj, attr);
  const long out = PyLong_AsLong(v.ptr());
  if (out == -1 && PyErr_Occurred()) throw nb::python_error();
  return out;
}
// obj.<name> += 1 (read from Python: the attribute may have been changed there)
inline void incr(PyObject* obj, PyObject* attr) { set_long(obj, attr, get_long(obj, attr) + 1); }

struct Names {
  PyObject *info, *repeated, *measurement_rejected, *output_rejected, *compute_time, *w_exit,
      *pred_error, *pred_error_nominal, *slack, *fallback, *terminal, *qp_status, *qp_iter,
      *demand, *k_prev, *step_last_t, *step_last_tau, *step_last_q, *fallbacks, *relaxations,
      *soft_solves, *w_exits, *certificate_violations, *base, *end, *ref_end, *cap, *computed,
      *updates, *changes, *guard_tripped_at, *prepare, *grid_index, *safe_torque, *copy, *step_last_x, *stale,
      *measurement_stale;
  Names();
};
const Names& names();

}  // namespace hp::py
