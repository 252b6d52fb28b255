// The step of RobustAdaptiveMPC (aprmpc/control/mpc.py, `_step`) and Controller.step around it.
// Every block says which lines of the Python reference it mirrors; the order of operations
// is kept so that both paths compute the same numbers up to rounding.
#include "hotpath.hpp"

#include <algorithm>
#include <cstring>
#include <functional>

#include "pyutil.hpp"

namespace hp {

namespace py {
Names::Names()
    : info(name("info")), repeated(name("repeated")),
      measurement_rejected(name("measurement_rejected")),
      output_rejected(name("output_rejected")), compute_time(name("compute_time")),
      w_exit(name("w_exit")), pred_error(name("pred_error")),
      pred_error_nominal(name("pred_error_nominal")), slack(name("slack")),
      fallback(name("fallback")), terminal(name("terminal")), qp_status(name("qp_status")),
      qp_iter(name("qp_iter")), demand(name("demand")), k_prev(name("_k_prev")),
      step_last_t(name("_step_last_t")), step_last_tau(name("_step_last_tau")),
      step_last_q(name("_step_last_q")), fallbacks(name("fallbacks")),
      relaxations(name("relaxations")), soft_solves(name("soft_solves")),
      w_exits(name("w_exits")), certificate_violations(name("certificate_violations")),
      base(name("base")), end(name("end")), ref_end(name("ref_end")), cap(name("cap")),
      computed(name("computed")), updates(name("updates")), changes(name("changes")),
      guard_tripped_at(name("guard_tripped_at")),
      prepare(name("prepare")), grid_index(name("_grid_index")),
      safe_torque(name("_safe_torque")), copy(name("copy")),
      step_last_x(name("_step_last_x")), stale(name("_stale")),
      measurement_stale(name("measurement_stale")) {}
const Names& names() {
  static const Names n;
  return n;
}
}  // namespace py

namespace {

using clk = std::chrono::steady_clock;
constexpr int QP_OK = 0, QP_RELAXED = 1, QP_FALLBACK = 2, QP_SOFT = 3;

nb::handle item(const nb::dict& d, const char* key) {
  PyObject* v = PyDict_GetItemString(d.ptr(), key);
  if (!v) throw std::invalid_argument(std::string("hot path spec: missing ") + key);
  return v;
}
[[noreturn]] void bad(const char* k, const char* what) {
  throw std::invalid_argument(std::string("hot path spec: ") + k + ": " + what);
}
template <class T>
T cast(const nb::dict& d, const char* k) {
  try {
    return nb::cast<T>(item(d, k));
  } catch (const std::exception& e) {
    bad(k, e.what());
  }
}
double f64(const nb::dict& d, const char* k) { return cast<double>(d, k); }
long i64(const nb::dict& d, const char* k) { return cast<long>(d, k); }
bool flag(const nb::dict& d, const char* k) { return cast<bool>(d, k); }
using CArr = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
Vec vec(const nb::dict& d, const char* k, long size = -1) {
  auto a = cast<CArr>(d, k);
  if (size >= 0 && static_cast<long>(a.size()) != size) bad(k, "wrong size");
  return CMapV(a.data(), static_cast<long>(a.size()));
}
RowMat mat(const nb::dict& d, const char* k, long rows, long cols) {
  auto a = cast<CArr>(d, k);
  if (static_cast<long>(a.size()) != rows * cols) bad(k, "wrong shape");
  return CMapM(a.data(), rows, cols);
}
std::vector<int> ints(const nb::dict& d, const char* k) {
  std::vector<int> out;
  try {
    for (nb::handle h : item(d, k)) out.push_back(nb::cast<int>(h));
  } catch (const std::exception& e) {
    bad(k, e.what());
  }
  return out;
}
Kron2 kron(const nb::dict& d, const char* k) {
  RowMat m = mat(d, k, 2, 2);
  return Kron2{m(0, 0), m(0, 1), m(1, 0), m(1, 1)};
}
Arr shared(const nb::dict& d, const char* k, long size) {
  Arr a = cast<Arr>(d, k);
  if (static_cast<long>(a.size()) != size) bad(k, "wrong size of a shared array");
  return a;
}

// a float64 1-D buffer of length n into out (any stride); false when it is not one
bool read_vector(PyObject* obj, long n, double* out) {
  Py_buffer view;
  if (PyObject_GetBuffer(obj, &view, PyBUF_RECORDS_RO) != 0) {
    PyErr_Clear();
    return false;
  }
  bool ok = view.ndim == 1 && view.shape[0] == n && view.itemsize == 8 && view.format &&
            (std::strcmp(view.format, "d") == 0 || std::strcmp(view.format, "<d") == 0 ||
             std::strcmp(view.format, "=d") == 0);
  if (ok) {
    const char* p = static_cast<const char*>(view.buf);
    for (long i = 0; i < n; ++i) std::memcpy(out + i, p + i * view.strides[0], sizeof(double));
  }
  PyBuffer_Release(&view);
  return ok;
}

}  // namespace

// ------------------------------------------------------------------------------------ set-up
Hotpath::Hotpath(nb::dict d) {
  n_ = static_cast<int>(i64(d, "n"));
  nq_ = static_cast<int>(i64(d, "nq"));
  nx_ = 2 * n_;
  Np_ = static_cast<int>(i64(d, "Np"));
  nr_ = static_cast<int>(i64(d, "nr"));
  N_ = Np_ * n_;
  Ts_ = f64(d, "Ts");
  t0_ = f64(d, "t0");
  const int n = n_, nx = nx_, Np = Np_, nr = nr_;
  if (n > 64) throw std::invalid_argument("the hot path supports up to 64 joints");
  inertial_ = flag(d, "inertial");
  adapt_ = flag(d, "adapt");
  has_bias_ = flag(d, "has_bias");
  tube_ = flag(d, "tube");
  terminal_ = flag(d, "terminal");
  soft_ = flag(d, "soft_constraints");
  screening_ = flag(d, "screening");
  refresh_tol_ = f64(d, "refresh_tol");
  row_tol_ = f64(d, "row_tol");
  soft_penalty_ = f64(d, "soft_penalty");
  bias_term_ = vec(d, "bias_term", n_);
  bias_term_check_ = vec(d, "bias_term_check", n_);
  adapt_ids_ = ints(d, "adapt_ids");
  table_joints_ = ints(d, "table_joints");
  table_cols_ = ints(d, "table_cols");
  pc_ = static_cast<int>(table_cols_.size());
  tau_max_ = vec(d, "tau_max", n);
  a_bar_ = vec(d, "a_bar", n);
  a_eff_cert_ = vec(d, "a_eff_cert", n);
  eps_ = vec(d, "eps", nx);
  delta_A_cert_ = mat(d, "delta_A_cert", nx, nx);
  delta_B_cert_ = vec(d, "delta_B_cert", nx);
  hN_ = vec(d, "hN", nx);
  x_lo_ = vec(d, "x_lo", nx);
  x_hi_ = vec(d, "x_hi", nx);
  d_cap_ = vec(d, "d_cap", nx);
  brake_c_ = vec(d, "brake_c", n);
  beta_ = vec(d, "beta", nx);
  extent_ = vec(d, "extent", nx);
  soft_scale_ = vec(d, "soft_scale", static_cast<long>(Np) * nr);
  bias_tau_ = vec(d, "bias_tau", Np);
  bias_tau2_ = vec(d, "bias_tau2", Np);
  pi_scale_ = vec(d, "pi_scale");
  pi0_ = vec(d, "pi0");
  plo_ = vec(d, "plausible_lo", nx);
  phi_ = vec(d, "plausible_hi", nx);
  Av_target_ = mat(d, "Av_target", n, nx);
  A_bar_ = mat(d, "A_bar", nx, nx);
  rows_lo_ = mat(d, "rows_lo", Np, nr);
  rows_hi_ = mat(d, "rows_hi", Np, nr);
  V_ = kron(d, "V2");
  Vinv_ = kron(d, "V2_inv");
  tube_alpha_ = vec(d, "tube_alpha");
  tube_beta_ = vec(d, "tube_beta", tube_alpha_.size());
  tube_tail_ = vec(d, "tube_tail", nx);
  tube_lam_ = f64(d, "tube_lam");
  qpconf_.eps_abs = f64(d, "eps_abs");
  qpconf_.eps_rel = f64(d, "eps_rel");
  qpconf_.eps_infeasible = f64(d, "eps_infeasible");
  qpconf_.max_iter = static_cast<int>(i64(d, "max_iter"));
  qpconf_.max_iter_in = static_cast<int>(i64(d, "max_iter_in"));
  qpconf_.max_iter_after_failure = static_cast<int>(i64(d, "max_iter_after_failure"));
  qpconf_.failure_memory = static_cast<int>(i64(d, "failure_memory"));
  qpconf_.max_iter_soft = static_cast<int>(i64(d, "max_iter_soft"));
  qpconf_.verbose = flag(d, "verbose");
  qpconf_.unconstrained_first = flag(d, "unconstrained_first");

  // Python objects
  ctrl_ = nb::borrow(item(d, "controller"));
  table_ = nb::borrow(item(d, "table"));
  model_obj_ = nb::borrow(item(d, "model"));
  controller_step_ = nb::borrow(item(d, "controller_step"));
  tau_tmpl_ = nb::borrow(item(d, "tau_template"));
  last_tau_arr_ = nb::borrow(item(d, "last_tau"));
  last_q_arr_ = nb::borrow(item(d, "last_q"));
  last_x_arr_ = nb::borrow(item(d, "last_x"));
  stale_arr_ = nb::borrow(item(d, "stale"));
  demand_arr_ = nb::borrow(item(d, "demand"));
  tau_tmpl_p_ = shared(d, "tau_template", n).data();  // kept alive by the objects above
  last_tau_p_ = shared(d, "last_tau", n).data();
  last_q_p_ = shared(d, "last_q", nq_).data();
  last_x_p_ = shared(d, "last_x", nx).data();
  {
    auto m = cast<MaskArr>(d, "stale");
    if (static_cast<long>(m.size()) != n) bad("stale", "wrong size of a shared array");
    stale_p_ = m.data();
  }
  demand_p_ = shared(d, "demand", n).data();
  last_dU_ = shared(d, "last_dU", N_);
  plan_E_ = shared(d, "plan_E", static_cast<long>(Np) * nx);
  plan_end_ = shared(d, "plan_end", nx);
  accel_res_ = shared(d, "accel_residual", n);
  timings_ = shared(d, "timings", 5);
  block_ = i64(d, "table_block");
  ndarray_type_ = reinterpret_cast<PyTypeObject*>(item(d, "ndarray_type").ptr());

  dyn_ = std::make_unique<Dynamics>(model_obj_.ptr());
  if (dyn_->nv() != n) throw std::invalid_argument("hot path spec: nv mismatch");
  zoh_ = std::make_unique<Zoh>(n, Ts_);
  {
    RowSpec rs;
    rs.n = n;
    rs.Ts = Ts_;
    rs.Av_target = Av_target_;
    rs.A_bar = A_bar_;
    rs.V = V_;
    rs.Vinv = Vinv_;
    rs.a_bar = a_bar_;
    rs.table_cols = table_cols_;
    rs.table_joints = table_joints_;
    rowk_ = std::make_unique<RowKernel>(dyn_.get(), std::move(rs));
  }

  CondenseSpec cs;
  cs.n = n;
  cs.nx = nx;
  cs.Np = Np;
  cs.nr = nr;
  cs.braking = flag(d, "braking_rows");
  cs.brake_c = brake_c_;
  RowMat Qstack = mat(d, "Qstack", static_cast<long>(Np) * nx, nx);
  for (int i = 0; i < Np; ++i) cs.Qs.push_back(Qstack.block(i * nx, 0, nx, nx));
  cs.Rs = mat(d, "Rs", n, n);
  cs.Vinv = Vinv_;
  cs.terminal = terminal_;
  cond_ = std::make_unique<Condenser>(cs);
  // the weights once the bias guard trips (MPCSettings.guard_detune; empty: none)
  detune_ = flag(d, "detune");
  if (detune_) {
    detuned_Rs_ = mat(d, "detuned_Rs", n, n);
    detuned_H_ = mat(d, "detuned_H", nx, nx);
  }
  qp_red_ = std::make_unique<DenseQP>(N_, nr + nx, qpconf_);
  qp_full_ = std::make_unique<DenseQP>(N_, Np * nr + nx, qpconf_);

  if (inertial_) {
    EstimatorSpec es;
    es.n = n;
    es.p = static_cast<int>(i64(d, "est_p"));
    es.order = static_cast<int>(i64(d, "est_order"));
    es.hold_steps = static_cast<int>(i64(d, "est_hold_steps"));
    es.block = static_cast<int>(i64(d, "est_block"));
    es.Ts = Ts_;
    es.forget_slow = f64(d, "est_forget_slow");
    es.forget_fast = f64(d, "est_forget_fast");
    es.change_ratio = f64(d, "est_change_ratio");
    es.change_reset = flag(d, "est_change_reset");
    es.floor_ratio = f64(d, "est_floor_ratio");
    es.a_fast = f64(d, "est_a_fast");
    es.a_slow = f64(d, "est_a_slow");
    es.has_bias = has_bias_;
    es.guard = flag(d, "est_guard");
    es.guard_steps = static_cast<int>(i64(d, "est_guard_steps"));
    es.guard_a = f64(d, "est_guard_a");
    es.guard_swing2 = f64(d, "est_guard_swing2");
    es.guard_unit = vec(d, "est_guard_unit", n);
    es.guard_gap = static_cast<int>(i64(d, "est_guard_gap"));
    es.guard_reversals = static_cast<int>(i64(d, "est_guard_reversals"));
    es.cols = ints(d, "est_cols");
    es.rest = ints(d, "est_rest");
    es.pi_all0 = vec(d, "est_pi_all0");
    es.R_diag = vec(d, "est_R_diag", n);
    es.p0_diag = vec(d, "est_p0_diag", es.p);
    es.bias_bound = vec(d, "est_bias_bound", n);
    es.F = mat(d, "est_F", es.order, es.order);
    es.L = vec(d, "est_L", es.order);
    const long pcs = static_cast<long>(es.cols.size());
    if (es.block == 1) {
      es.map = mat(d, "est_map", 10, es.p);
      es.pi_nominal = vec(d, "est_pi_nominal", 10);
    } else if (es.block == 2) {
      Vec mref = vec(d, "est_m_ref"), len = vec(d, "est_length", mref.size());
      RowMat J_to_pi = mat(d, "est_J_to_pi", 10, 16);
      for (long b = 0; b < mref.size(); ++b) es.bodies.push_back({mref[b], len[b], J_to_pi});
      es.std = vec(d, "est_std", es.p);
      es.lo = vec(d, "est_lo", es.p);
      es.hi = vec(d, "est_hi", es.p);
    }
    inertial_obj_ = nb::borrow(item(d, "inertial_obj"));
    est_ = std::make_unique<Estimator>(es, item(d, "nominal_model").ptr());
    est_->theta = vec(d, "est_theta", es.p);
    est_->P = mat(d, "est_P", es.p, es.p);
    est_->bstate = mat(d, "est_bstate", es.order, n);
    est_->pi = vec(d, "est_pi", pcs);
    est_->dpi = mat(d, "est_dpi", pcs, es.p);
    est_->e_fast = f64(d, "est_e_fast");
    est_->e_slow = f64(d, "est_e_slow");
    est_->updates = i64(d, "est_updates");
    est_->changes = i64(d, "est_changes");
    est_->hold = i64(d, "est_hold");
    est_->guard = mat(d, "est_guard_state", 6, n);
    est_->tripped_at = i64(d, "est_tripped_at");
    tripped_seen_ = est_->tripped_at;
    est_theta_ = shared(d, "est_theta", es.p);
    est_P_ = shared(d, "est_P", static_cast<long>(es.p) * es.p);
    est_bstate_ = shared(d, "est_bstate", static_cast<long>(es.order) * n);
    est_pi_ = shared(d, "est_pi", pcs);
    est_resid_ = shared(d, "est_last_residual", n);
    est_guard_ = shared(d, "est_guard_state", 6L * n);
    pi_tab_ = est_->pi;
  }

  // controller state at reset
  plan_age_ = Np;
  x_prev_ = Vec::Zero(nx);
  tau_prev_ = Vec::Zero(n);
  x_pred_ = Vec::Zero(nx);
  x_pred_nom_ = Vec::Zero(nx);
  last_dU_v_ = Vec::Zero(N_);
  plan_end_v_ = Vec::Zero(nx);
  plan_E_v_ = RowMat::Zero(Np, nx);
  warm_ = Vec::Zero(N_);
  Bv_prev_ = RowMat::Zero(n, n);
  Minv_prev_ = RowMat::Zero(n, n);
  Uff_ = RowMat::Zero(Np, n);
  Aq_ = RowMat::Zero(n, n);
  Av_ = RowMat::Zero(n, n);
  Minv_w_ = RowMat::Zero(n, n);
  Yfull_ = RowMat::Zero(n, 10 * dyn_->nbodies());
  e0_ = Vec::Zero(nx);
  lfull_ = Vec::Zero(static_cast<long>(Np) * nr + nx);
  ufull_ = Vec::Zero(static_cast<long>(Np) * nr + nx);
  lb_ = Vec::Zero(N_);
  ub_ = Vec::Zero(N_);
  xsol_ = Vec::Zero(N_);
  tau_ = Vec::Zero(n);
  du0_ = Vec::Zero(n);
  xbuf_ = Vec::Zero(nx);
  params_w_ = Vec::Zero(pc_);
  c_w_ = Vec::Zero(nx);
  w_nx_ = Vec::Zero(nx);
  w_nx2_ = Vec::Zero(nx);
  w_nx3_ = Vec::Zero(nx);
  w_n_ = Vec::Zero(n);
  w_n2_ = Vec::Zero(n);
  w_n3_ = Vec::Zero(n);
  ref_w_ = Vec::Zero(nr);
  xmid_w_ = Vec::Zero(nx);
  prevx_w_ = Vec::Zero(nx);
  amid_w_ = Vec::Zero(n);
  w_nxnx_ = RowMat::Zero(nx, nx);
  w_nxnx2_ = RowMat::Zero(nx, nx);
  w_nn_ = RowMat::Zero(n, n);
  w_nxn_ = RowMat::Zero(nx, n);
  w_nnx_ = RowMat::Zero(n, nx);
  lu_w_ = RowMat::Zero(n, n);
  piv_w_.assign(n, 0);
  Z_ = RowMat::Zero(Np, nx);
  bind_table();
}

Hotpath::~Hotpath() = default;

int Hotpath::traverse(visitproc visit, void* arg) {
  for (nb::object* o : {&ctrl_, &table_, &model_obj_, &inertial_obj_, &controller_step_,
                        &tau_tmpl_, &last_tau_arr_, &last_q_arr_, &last_x_arr_, &stale_arr_,
                        &demand_arr_})
    Py_VISIT(o->ptr());
  return 0;
}

void Hotpath::clear() {
  for (nb::object* o : {&ctrl_, &table_, &inertial_obj_, &controller_step_, &tau_tmpl_,
                        &last_tau_arr_, &last_q_arr_, &last_x_arr_, &stale_arr_, &demand_arr_})
    o->reset();
}

// -------------------------------------------------------------------------------- helpers
long Hotpath::grid_index(double t) {
  // RobustAdaptiveMPC._grid_index; off the grid the Python method raises its ValueError
  const double kd = std::nearbyint((t - t0_) / Ts_);
  const long k = static_cast<long>(kd);
  if (k < 0 || std::abs(t - t0_ - static_cast<double>(k) * Ts_) > 1e-6 * Ts_ + 1e-12 * std::abs(t)) {
    nb::object r = nb::steal(PyObject_CallMethodOneArg(ctrl_.ptr(), py::names().grid_index,
                                                       nb::float_(t).ptr()));
    if (!r.is_valid()) throw nb::python_error();
    return nb::cast<long>(r);
  }
  return k;
}

nb::object Hotpath::new_tau_array() {
  // tau_template is a numpy array of shape (n,): write tau into it, return a copy
  double* p = tau_tmpl_p_;
  std::memcpy(p, tau_.data(), sizeof(double) * n_);
  PyObject* out = PyObject_CallMethodNoArgs(tau_tmpl_.ptr(), py::names().copy);
  if (!out) throw nb::python_error();
  return nb::steal(out);
}

void Hotpath::mirror_estimator() {
  const auto& N = py::names();
  Estimator& e = *est_;
  const int p = e.s.p;
  if (p) {
    MapV(est_theta_.data(), p) = e.theta;
    MapM(est_P_.data(), p, p) = e.P;
    MapV(est_pi_.data(), e.pi.size()) = e.pi;
  }
  MapM(est_bstate_.data(), e.s.order, n_) = e.bstate;
  MapV(est_resid_.data(), n_) = e.last_residual;
  MapM(est_guard_.data(), 6, n_) = e.guard;
  if (e.tripped_at != tripped_seen_) {
    py::set_long(inertial_obj_.ptr(), N.guard_tripped_at, e.tripped_at);
    tripped_seen_ = e.tripped_at;
  }
  py::set_long(inertial_obj_.ptr(), N.updates, e.updates);
  if (e.changes != changes_seen_) {
    py::set_long(inertial_obj_.ptr(), N.changes, e.changes);
    changes_seen_ = e.changes;
  }
}

// ------------------------------------------------------------------------------ the step
nb::object Hotpath::step(nb::handle t, nb::handle x) {
  // Controller.step, for the usual call: a finite float t after the last one, a float64
  // numpy vector x of shape (nx,) within the plausible box. Anything else goes to the
  // Python method, which raises or applies the safe torque exactly as it always did.
  const auto start = clk::now();
  const auto& N = py::names();
  PyObject* self = ctrl_.ptr();
  auto delegate = [&]() {
    PyObject* r = PyObject_CallFunctionObjArgs(controller_step_.ptr(), self, t.ptr(), x.ptr(),
                                               nullptr);
    if (!r) throw nb::python_error();
    return nb::steal(r);
  };
  if (!PyFloat_Check(t.ptr())) return delegate();
  const double tv = PyFloat_AS_DOUBLE(t.ptr());
  if (!std::isfinite(tv)) return delegate();
  if (Py_TYPE(x.ptr()) != ndarray_type_) return delegate();
  if (!read_vector(x.ptr(), nx_, xbuf_.data())) return delegate();
  {
    nb::object last = py::get(self, N.step_last_t);
    if (!last.is_none()) {
      const double lv = PyFloat_AsDouble(last.ptr());
      if (lv == -1.0 && PyErr_Occurred()) throw nb::python_error();
      const double tol = 1e-12 * std::max(1.0, std::abs(lv));
      if (tv < lv - tol || tv <= lv + tol) return delegate();
    }
  }
  for (int i = 0; i < nx_; ++i)
    if (!(xbuf_[i] >= plo_[i] && xbuf_[i] <= phi_[i])) return delegate();
  // stale joints (Controller._stale_joints): q and v the last accepted sample's bit for bit
  // while the joint moved
  bool stale = false;
  {
    nb::object lx = py::get(self, N.step_last_x);
    const double* p = nullptr;
    if (lx.ptr() == last_x_arr_.ptr()) {
      p = last_x_p_;
    } else if (!lx.is_none()) {
      if (!read_vector(lx.ptr(), nx_, prevx_w_.data())) return delegate();
      p = prevx_w_.data();
    }
    if (p && nq_ == n_)
      for (int i = 0; i < n_; ++i) {
        const bool s = xbuf_[i] == p[i] && xbuf_[n_ + i] == p[n_ + i] &&
                       std::abs(p[n_ + i]) * Ts_ > 1e-12 * (1.0 + std::abs(p[i]));
        stale_p_[i] = s;
        stale = stale || s;
      }
  }
  py::set_obj(self, N.stale, stale ? stale_arr_.ptr() : Py_None);
  std::memcpy(last_x_p_, xbuf_.data(), sizeof(double) * nx_);
  py::set_obj(self, N.step_last_x, last_x_arr_.ptr());
  nb::object info = py::get(self, N.info);
  py::set_bool(info.ptr(), N.repeated, false);
  py::set_bool(info.ptr(), N.measurement_rejected, false);
  py::set_bool(info.ptr(), N.measurement_stale, stale);
  nb::object tau = core_impl(tv, info.ptr(), stale ? stale_p_ : nullptr);
  double* lq = last_q_p_;
  std::memcpy(lq, xbuf_.data(), sizeof(double) * nq_);
  py::set_obj(self, N.step_last_q, last_q_arr_.ptr());
  const bool rejected = !tau_.allFinite();
  py::set_bool(info.ptr(), N.output_rejected, rejected);
  if (rejected) {
    PyObject* r = PyObject_CallMethodOneArg(self, N.safe_torque, t.ptr());
    if (!r) throw nb::python_error();
    tau = nb::steal(r);
    PyObject* c = PyObject_CallMethodNoArgs(tau.ptr(), N.copy);
    if (!c) throw nb::python_error();
    py::set(self, N.step_last_tau, c);
  } else {
    std::memcpy(last_tau_p_, tau_.data(), sizeof(double) * n_);
    py::set_obj(self, N.step_last_tau, last_tau_arr_.ptr());
  }
  py::set_float(self, N.step_last_t, tv);
  py::set_float(info.ptr(), N.compute_time,
                std::chrono::duration<double>(clk::now() - start).count());
  return tau;
}

void Hotpath::prepare() {
  if (k_prev_ < 0 || capture) return;
  const long k = k_prev_ + 1;
  read_table_scalars();
  ensure(k);
  const long r0 = k - base_;
  const double* A = tab_.A.data() + r0 * nx_ * nx_;
  const double* B = tab_.B.data() + r0 * nx_ * n_;
  if (qpconf_.unconstrained_first)  // the Riccati gains; G, C, H only if ProxQP is needed
    gains_ok_ = cond_->gains(A, B, tab_.D.data() + r0 * nx_);
  else
    cond_->matrices(A, B);
  prepared_k_ = k;
}

void Hotpath::detune() {
  // RobustAdaptiveMPC._step: the detuned weights from now on (the condenser's
  // precomputations depend on them: a new one), and nothing prepare() computed for this
  // window with the old ones is used
  CondenseSpec cs = cond_->s;
  cs.Qs.back() = detuned_H_;
  cs.Rs = detuned_Rs_;
  cond_ = std::make_unique<Condenser>(cs);
  prepared_k_ = -1;
  detune_ = false;  // (ctrl.detuned follows from the mirrored guard_tripped_at)
}

void Hotpath::ensure_matrices() {
  if (mats_ready_) return;
  cond_->matrices(tab_A(), tab_B());
  cond_->gradient(tab_A(), tab_B());
  mats_ready_ = true;
}

nb::object Hotpath::core(double t, nb::handle x) {
  if (!read_vector(x.ptr(), nx_, xbuf_.data()))
    throw nb::type_error("x must be a float64 vector of shape (nx,)");
  const auto& NM = py::names();
  nb::object info = py::get(ctrl_.ptr(), NM.info);
  // the stale joints Controller.step found (None: none)
  const bool* st = nullptr;
  nb::object so = py::get(ctrl_.ptr(), NM.stale);
  if (!so.is_none()) {
    auto m = nb::cast<CMaskArr>(so);
    if (static_cast<int>(m.size()) != n_)
      throw std::invalid_argument("_stale must be a bool mask of shape (nv,)");
    std::copy(m.data(), m.data() + n_, stale_w_.begin());
    st = stale_w_.data();
  }
  return core_impl(t, info.ptr(), st);
}

nb::object Hotpath::core_impl(double t, PyObject* info, const bool* st) {
  const auto& NM = py::names();
  const int n = n_, nx = nx_, Np = Np_, nr = nr_;
  const auto c0 = clk::now();
  const double* x = xbuf_.data();
  const long k = grid_index(t);
  read_table_scalars();
  const bool consecutive = k_prev_ >= 0 && k == k_prev_ + 1;
  // stale joints st (null: none): predicted by the model; the estimator and the residual
  // check pause over the samples into and out of them (mpc.py, _step)
  const bool paired = consecutive && !st && !prev_stale_;
  prev_stale_ = st != nullptr;
  if (st && consecutive)
    for (int i = 0; i < n; ++i)
      if (st[i]) {
        xbuf_[i] = x_pred_[i];
        xbuf_[n + i] = x_pred_[n + i];
      }
  // 1. estimator and residual check with the sample k-1 -> k
  bool w_exit = false;
  if (consecutive) {
    double *rp = w_nx_.data(), *rn = w_nx2_.data();
    double s1 = 0.0, s2 = 0.0;
    for (int i = 0; i < nx; ++i) {
      rp[i] = x[i] - x_pred_[i];
      rn[i] = x[i] - x_pred_nom_[i];
      s1 += rp[i] * rp[i];
      s2 += rn[i] * rn[i];
    }
    py::set_float(info, NM.pred_error, std::sqrt(s1));
    py::set_float(info, NM.pred_error_nominal, std::sqrt(s2));
    // acc = Minv_prev solve(Bv_prev, r_pred_v)
    double* lu = lu_w_.data();
    std::copy(Bv_prev_.data(), Bv_prev_.data() + n * n, lu);
    lu_factor(n, lu, piv_w_.data());
    double* y = w_n_.data();
    for (int i = 0; i < n; ++i) y[i] = rp[n + i];
    lu_solve(n, lu, piv_w_.data(), y, 1, 1);
    double* acc = accel_res_.data();
    gemv_n(n, n, Minv_prev_.data(), n, y, acc);
    if (tube_ && paired) {
      for (int i = 0; i < n; ++i)
        if (std::abs(acc[i]) > a_bar_[i] * (1 + 1e-9)) w_exit = true;
      if (w_exit) py::incr(ctrl_.ptr(), NM.w_exits);
    }
    if (inertial_ && paired) {
      est_->update(x_prev_.data(), x, tau_prev_.data());
      mirror_estimator();
      if (adapt_) push_estimate(k);
      if (detune_ && est_->tripped_at >= 0) detune();
    }
  }
  const auto c1 = clk::now();
  // 2. model along the reference
  const long fresh = ensure(k);
  const long r0 = k - base_;
  r0_ = r0;
  feedforward(r0);
  const double* xr0 = tab_.xr.data() + r0 * nx;
  for (int i = 0; i < nx; ++i) e0_[i] = x[i] - xr0[i];
  const double* A0 = tab_.A.data() + r0 * nx * nx;
  const double* B0 = tab_.B.data() + r0 * nx * n;
  const double* D0 = tab_.D.data() + r0 * nx;
  const auto c2 = clk::now();
  // 3. QP data (what prepare() computed for this window unless rows of it were recomputed:
  // the Riccati gains, or with unconstrained_first off G, C, H; those only when ProxQP runs)
  const bool prepared = prepared_k_ == k && fresh == 0;
  if (prepared) ++prepared_steps;
  cond_->free_response(A0, D0, e0_.data());
  if (qpconf_.unconstrained_first) {  // g with G, C, H: only if ProxQP runs
    if (!prepared) gains_ok_ = cond_->gains(A0, B0, D0);
    mats_ready_ = false;
  } else {
    if (!prepared) cond_->matrices(A0, B0);
    cond_->gradient(A0, B0);
    mats_ready_ = true;
  }
  prepared_k_ = -1;
  bounds(r0);
  bool enforce = terminal_ && terminal_next_ && tab_.term_ok.data()[r0 + Np];
  if (enforce && inertial_ && has_bias_) {  // _bias_in_budget
    const double* b = est_->bias();
    for (int i = 0; i < n; ++i)
      if (!(std::abs(b[i]) <= bias_term_[i])) enforce = false;
  }
  set_terminal_bounds(enforce);
  for (long i = 0; i < N_ - n; ++i) warm_[i] = last_dU_v_[n + i];
  {
    const long rl = (k + Np - 1) - base_;
    double* w = warm_.data() + (N_ - n);
    gemv_n(n, nx, tab_.K.data() + rl * n * nx, nx, plan_end_v_.data(), w);
    const double* vt = tab_.v_term.data() + rl * n;
    for (int i = 0; i < n; ++i) w[i] += vt[i];
  }
  const auto c3 = clk::now();
  // 4. solve, relax, soften, fall back
  solver_ns = 0.0;
  if (capture) calls.clear();
  int iters = 0, it = 0;
  // CondensedQP.set_max_iter: the lower limit while one of the last failure_memory steps'
  // first QP failed (QPSettings.max_iter_after_failure)
  set_iteration_limit(troubled_ ? std::min(qpconf_.max_iter, qpconf_.max_iter_after_failure)
                                : qpconf_.max_iter);
  bool ok = solve(&iters);
  troubled_ = ok ? std::max(troubled_ - 1, 0) : qpconf_.failure_memory;
  int status = QP_OK;
  if (!ok && enforce) {
    set_terminal_bounds(false);
    ok = solve(&it);
    iters += it;
    status = QP_RELAXED;
  } else if (terminal_ && !enforce) {
    status = QP_RELAXED;
  }
  if (!ok && soft_) {
    ok = solve_soft(&it);
    iters += it;
    if (ok) {
      status = QP_SOFT;
      py::incr(ctrl_.ptr(), NM.soft_solves);
    }
  }
  py::set_float(info, NM.slack, status == QP_SOFT ? slack_ : 0.0);
  const auto c4 = clk::now();
  if (ok) {
    du0_ = xsol_.head(n);
    last_dU_v_ = xsol_;
    if (used_unconstrained_) {  // its rollout is the plan
      plan_E_v_ = Epred_;
    } else {
      cond_->response(A0, B0, xsol_.data(), Z_);
      plan_E_v_ = Z_ + cond_->E;
    }
    plan_age_ = 0;
    py::set_bool(info, NM.fallback, false);
    plan_end_v_ = plan_E_v_.row(Np - 1).transpose();
    terminal_next_ = false;
    if (terminal_) {  // TerminalSet.contains
      Vinv_.left(n, plan_end_v_, w_nx3_);
      terminal_next_ = true;
      for (int i = 0; i < nx; ++i)
        if (!(std::abs(w_nx3_[i]) <= beta_[i] + 1e-9)) terminal_next_ = false;
    }
    MapV(last_dU_.data(), N_) = last_dU_v_;
    MapM(plan_E_.data(), Np, nx) = plan_E_v_;
    MapV(plan_end_.data(), nx) = plan_end_v_;
  } else {
    fallback(k);
    status = QP_FALLBACK;
    py::incr(ctrl_.ptr(), NM.fallbacks);
    py::set_bool(info, NM.fallback, true);
    terminal_next_ = false;
  }
  if (status == QP_RELAXED) py::incr(ctrl_.ptr(), NM.relaxations);
  py::set_bool(info, NM.terminal, enforce && status == QP_OK);
  // tau = clip(u_ff(0) + du0); the demand before clipping goes to info.demand
  {
    double* dem = demand_p_;
    for (int i = 0; i < n; ++i) {
      const double d = Uff_(0, i) + du0_[i];
      dem[i] = d;
      const double lo = std::min(d, tau_max_[i]);  // np.minimum, then np.maximum (NaN kept)
      tau_[i] = std::max(lo, -tau_max_[i]);
    }
    py::set_obj(info, NM.demand, demand_arr_.ptr());
  }
  // 5. one-step prediction for the next residual check
  double* dua = w_n2_.data();
  for (int i = 0; i < n; ++i) dua[i] = tau_[i] - Uff_(0, i);
  {
    const double* xr1 = xr0 + nx;
    double* pa = w_nx_.data();
    double* pb = w_nx2_.data();
    gemv_n(nx, nx, A0, nx, e0_.data(), pa);
    gemv_n(nx, n, B0, n, dua, pb);
    for (int i = 0; i < nx; ++i) x_pred_[i] = ((xr1[i] + pa[i]) + pb[i]) + D0[i];
  }
  if (inertial_) {
    double* du = w_n3_.data();
    if (adapt_) {
      const double* tr = tab_.tau_rest.data() + r0 * n;
      const double* Y = tab_.Y.data() + r0 * n * pc_;
      for (int i = 0; i < n; ++i) {
        double acc = 0.0;
        for (int j = 0; j < pc_; ++j) acc += Y[i * pc_ + j] * pi0_[j];
        du[i] = Uff_(0, i) - (tr[i] + acc);
      }
    } else {
      const double* u0 = tab_.u.data() + r0 * n;
      for (int i = 0; i < n; ++i) du[i] = Uff_(0, i) - u0[i];
    }
    gemv_n(nx, n, B0, n, du, w_nx_.data());
    for (int i = 0; i < nx; ++i) x_pred_nom_[i] = x_pred_[i] + w_nx_[i];
  } else {
    x_pred_nom_ = x_pred_;
  }
  const CMapM B0m(B0, nx, n);
  Bv_prev_ = B0m.bottomRows(n);
  Minv_prev_ = CMapM(tab_.Minv.data() + r0 * n * n, n, n);
  k_prev_ = k;
  std::copy(x, x + nx, x_prev_.data());
  tau_prev_ = tau_;
  py::set_long(ctrl_.ptr(), NM.k_prev, k);
  py::set_bool(info, NM.w_exit, w_exit);
  py::set_long(info, NM.qp_status, status);
  py::set_long(info, NM.qp_iter, iters);
  const auto c5 = clk::now();
  double* tm = timings_.data();
  auto sec = [](clk::duration d) { return std::chrono::duration<double>(d).count(); };
  tm[0] = sec(c1 - c0);
  tm[1] = sec(c2 - c1);
  tm[2] = sec(c3 - c2);
  tm[3] = sec(c4 - c3);
  tm[4] = sec(c5 - c4);
  return new_tau_array();
}

// --------------------------------------------------------------------------- QP bounds
void Hotpath::bounds(long r0) {
  // l, u of the state rows; the input box with the tube's tightening (mpc.py, step 3)
  const int n = n_, nx = nx_, Np = Np_, nr = nr_;
  const RowMat& Er = cond_->Erows;
  RowMat& KV = w_nnx_;
  Vec& ref = ref_w_;
  for (int j = 0; j < Np; ++j) {
    const double* xn = tab_.xr.data() + (r0 + j + 1) * nx;
    for (int i = 0; i < nx; ++i) ref[i] = xn[i];
    for (int i = nx; i < nr; ++i) ref[i] = brake_c_[i - nx] * xn[i - nx] + xn[i - n];
    for (int i = 0; i < nr; ++i) {
      lfull_[j * nr + i] = rows_lo_(j, i) - ref[i] - Er(j, i);
      ufull_[j * nr + i] = rows_hi_(j, i) - ref[i] - Er(j, i);
    }
    const double* uf = Uff_.row(j).data();
    if (tube_) {
      const CMapM K(tab_.K.data() + (r0 + j) * n * nx, n, nx);
      V_.right(n, K, KV);
      const double* ut = tab_.u_tight.data() + ((r0 + j) * (Np + 2) + j) * n;
      for (int i = 0; i < n; ++i) {
        double ueps = 0.0;
        for (int c = 0; c < nx; ++c) ueps += std::abs(KV(i, c)) * eps_[c];
        const double uhi = tau_max_[i] - ut[i] - ueps;
        lb_[j * n + i] = -uhi - uf[i];
        ub_[j * n + i] = uhi - uf[i];
      }
    } else {
      for (int i = 0; i < n; ++i) {
        lb_[j * n + i] = -tau_max_[i] - uf[i];
        ub_[j * n + i] = tau_max_[i] - uf[i];
      }
    }
  }
}

void Hotpath::set_terminal_bounds(bool enforce) {
  const int nx = nx_;
  const long off = static_cast<long>(Np_) * nr_;
  if (enforce) {
    Vec& z = w_nx3_;
    Vinv_.left(n_, cond_->E.row(Np_ - 1).transpose(), z);
    for (int i = 0; i < nx; ++i) {
      lfull_[off + i] = -beta_[i] - z[i];
      ufull_[off + i] = beta_[i] - z[i];
    }
  } else {
    lfull_.tail(nx).setConstant(-INF);
    ufull_.tail(nx).setConstant(INF);
  }
}

// ------------------------------------------------------------------------------ solves
void Hotpath::set_iteration_limit(int k) {
  if (k == max_iter_now_) return;
  max_iter_now_ = k;
  for (DenseQP* q : {qp_red_.get(), qp_full_.get()}) q->set_max_iter(k);  // not the soft QP
}

bool Hotpath::run_qp(DenseQP& qp, int which, const double* C, const double* l, const double* u,
                     const double* lb, const double* ub, const double* H, const double* g,
                     const double* warm, int* iters) {
  if (capture) {
    const int n = qp.n(), m = qp.n_in();
    calls.push_back({which, !qp.initialised(), CMapM(H, n, n), CMapM(C, m, n), CMapV(g, n),
                     CMapV(l, m), CMapV(u, m), CMapV(lb, n), CMapV(ub, n), CMapV(warm, n)});
  }
  const bool ok = qp.run(H, g, C, l, u, lb, ub, warm, iters);
  solver_ns += qp.last_ns;
  return ok;
}

bool Hotpath::rows_inside() const {
  // every state row of the plan whose response G x is Z_ within row_tol (CondensedQP.solve's
  // test of the screened solution)
  const int nx = nx_, Np = Np_, nr = nr_, n = n_;
  for (int j = 0; j < Np; ++j) {
    for (int i = 0; i < nr; ++i) {
      const double zi = i < nx ? Z_(j, i) : brake_c_[i - nx] * Z_(j, i - nx) + Z_(j, i - n);
      const long row = static_cast<long>(j) * nr + i;
      if (!(zi >= lfull_[row] - row_tol_ && zi <= ufull_[row] + row_tol_)) return false;
    }
  }
  return true;
}

bool Hotpath::unconstrained() {
  // CondensedQP._unconstrained: the Riccati minimiser if it satisfies the box and the
  // terminal rows exactly and every state row within row_tol
  if (!gains_ok_) return false;
  if (xsol_.size() != N_) xsol_.resize(N_);
  cond_->rollout(tab_A(), tab_B(), tab_D(), e0_.data(), xsol_.data(), Epred_);
  for (long i = 0; i < N_; ++i)
    if (!(xsol_[i] >= lb_[i] && xsol_[i] <= ub_[i])) return false;
  Z_ = Epred_ - cond_->E;  // G x
  if (terminal_) {  // C_f x = V^-1 G_Np x
    Vinv_.left(n_, Z_.row(Np_ - 1).transpose(), w_nx3_);
    const long m = static_cast<long>(Np_) * nr_;
    for (int i = 0; i < nx_; ++i)
      if (!(w_nx3_[i] >= lfull_[m + i] && w_nx3_[i] <= ufull_[m + i])) return false;
  }
  return rows_inside();
}

bool Hotpath::solve(int* iters) {
  // CondensedQP.solve: the unconstrained minimiser if it is feasible; else the screened QP
  // (last stage's rows, terminal rows, input box) first, its solution kept when it
  // satisfies every state row, else the full QP
  *iters = 0;
  used_unconstrained_ = qpconf_.unconstrained_first && unconstrained();
  if (used_unconstrained_) return true;
  ensure_matrices();
  const int nr = nr_;
  const long m = static_cast<long>(Np_) * nr;
  const RowMat& C = cond_->C;
  const double* H = cond_->H.data();
  const double* g = cond_->g.data();
  int it = 0;
  if (screening_) {
    const long off = m - nr;
    bool ok = run_qp(*qp_red_, 0, C.data() + off * N_, lfull_.data() + off, ufull_.data() + off,
                     lb_.data(), ub_.data(), H, g, warm_.data(), &it);
    *iters += it;
    if (ok) {
      xsol_ = CMapV(qp_red_->x(), N_);
      cond_->response(tab_A(), tab_B(), xsol_.data(), Z_);
      if (rows_inside()) return true;
    }
  }
  const bool ok = run_qp(*qp_full_, 1, C.data(), lfull_.data(), ufull_.data(), lb_.data(),
                         ub_.data(), H, g, warm_.data(), &it);
  *iters += it;
  if (ok) xsol_ = CMapV(qp_full_->x(), N_);
  return ok;
}

bool Hotpath::solve_soft(int* iters) {
  // CondensedQP.solve_soft: l - s sigma <= C_rows dU <= u + s sigma, s >= 0, cost + rho s
  const long N = N_, m = static_cast<long>(Np_) * nr_;
  ensure_matrices();
  if (!qp_soft_) {
    qp_soft_ = std::make_unique<DenseQP>(N + 1, 2 * m, qpconf_, true);  // see solve_soft
    qp_soft_->set_max_iter(std::min(qpconf_.max_iter, qpconf_.max_iter_soft));
  }
  Hs_ = RowMat::Zero(N + 1, N + 1);
  Hs_.topLeftCorner(N, N) = cond_->H;
  Hs_(N, N) = 1e-6;
  gs_.resize(N + 1);
  gs_.head(N) = cond_->g;
  gs_[N] = soft_penalty_;
  Cs_ = RowMat::Zero(2 * m, N + 1);
  Cs_.block(0, 0, m, N) = cond_->C.topRows(m);
  Cs_.block(0, N, m, 1) = -soft_scale_;
  Cs_.block(m, 0, m, N) = cond_->C.topRows(m);
  Cs_.block(m, N, m, 1) = soft_scale_;
  los_.resize(2 * m);
  his_.resize(2 * m);
  los_.head(m).setConstant(-INF);
  los_.tail(m) = lfull_.head(m);
  his_.head(m) = ufull_.head(m);
  his_.tail(m).setConstant(INF);
  lbs_.resize(N + 1);
  ubs_.resize(N + 1);
  lbs_.head(N) = lb_;
  lbs_[N] = 0.0;
  ubs_.head(N) = ub_;
  ubs_[N] = INF;
  warms_.resize(N + 1);
  warms_.head(N) = warm_;
  warms_[N] = 0.0;
  const bool ok = run_qp(*qp_soft_, 2, Cs_.data(), los_.data(), his_.data(), lbs_.data(),
                         ubs_.data(), Hs_.data(), gs_.data(), warms_.data(), iters);
  if (ok) {
    xsol_ = CMapV(qp_soft_->x(), N);
    slack_ = qp_soft_->x()[N];
  }
  return ok;
}

void Hotpath::fallback(long k) {
  // RobustAdaptiveMPC._fallback: the shifted plan plus K (e - e_plan), or the terminal law
  const int n = n_, nx = nx_;
  const long r = k - base_;
  const CMapM K(tab_.K.data() + r * n * nx, n, nx);
  plan_age_ += 1;
  if (plan_age_ < Np_) {
    for (int i = 0; i < nx; ++i) w_nx_[i] = e0_[i] - plan_E_v_(plan_age_ - 1, i);
    gemv_n(n, nx, K.data(), nx, w_nx_.data(), du0_.data());
    for (int i = 0; i < n; ++i) du0_[i] += last_dU_v_[static_cast<long>(plan_age_) * n + i];
  } else {
    gemv_n(n, nx, K.data(), nx, e0_.data(), du0_.data());
    const double* vt = tab_.v_term.data() + r * n;
    for (int i = 0; i < n; ++i) du0_[i] += vt[i];
  }
}

// ------------------------------------------------------------------------------ profiling
double Hotpath::bench(const std::string& what, int reps) {
  const long r0 = r0_;
  const double* A0 = tab_.A.data() + r0 * nx_ * nx_;
  const double* B0 = tab_.B.data() + r0 * nx_ * n_;
  const double* D0 = tab_.D.data() + r0 * nx_;
  std::function<void()> f;
  long computed_row = base_ + r0 + Np_;  // the newest row (recomputed in place)
  if (what == "row") f = [&] { compute_row(computed_row); };
  else if (what == "condense") f = [&] { cond_->condense(A0, B0, D0, e0_.data()); };
  else if (what == "matrices") f = [&] { cond_->matrices(A0, B0); };
  else if (what == "vectors") f = [&] { cond_->vectors(A0, B0, D0, e0_.data()); };
  else if (what == "gains") f = [&] { cond_->gains(A0, B0, D0); };
  else if (what == "rollout") f = [&] { cond_->rollout(A0, B0, D0, e0_.data(), xsol_.data(), Epred_); };
  else if (what == "unconstrained") f = [&] { unconstrained(); };
  else if (what == "bounds") f = [&] { bounds(r0); };
  else if (what == "feedforward") f = [&] { feedforward(r0); };
  else if (what == "response") f = [&] { cond_->response(A0, B0, xsol_.data(), Z_); };
  else if (what == "estimator" && est_) f = [&] { est_->update(x_prev_.data(), xbuf_.data(), tau_prev_.data()); };
  else if (what == "zoh") f = [&] {
    (*zoh_)(Aq_, Av_, Minv_w_, c_w_, w_nxnx_.data(), w_nxn_.data(), w_nx_.data());
  };
  else if (what == "rnea") f = [&] {
    dyn_->rnea(tab_.xr.data() + r0 * nx_, tab_.xr.data() + r0 * nx_ + n_, tab_.acc.data() + r0 * n_, w_n_.data());
  };
  else if (what == "aba") f = [&] {
    dyn_->aba_derivatives(tab_.xr.data() + r0 * nx_, tab_.xr.data() + r0 * nx_ + n_, tab_.u.data() + r0 * n_,
                          Aq_.data(), Av_.data(), Minv_w_.data());
  };
  else if (what == "regressor") f = [&] {
    dyn_->regressor(tab_.xr.data() + r0 * nx_, tab_.xr.data() + r0 * nx_ + n_, tab_.acc.data() + r0 * n_, Yfull_.data());
  };
  else if (what == "input_terms" && tube_) f = [&] {
    input_terms(CMapM(tab_.K.data() + r0 * n_ * nx_, n_, nx_), tab_.u_tight.data() + r0 * (Np_ + 2) * n_);
  };
  else throw std::invalid_argument("bench: unknown piece " + what);
  double best = 1e300;
  for (int i = 0; i < reps; ++i) {
    const auto t0 = clk::now();
    f();
    best = std::min(best, std::chrono::duration<double, std::nano>(clk::now() - t0).count());
  }
  return best;
}

// ------------------------------------------------------------------------------ capture
nb::dict Hotpath::views() {
  nb::dict d;
  nb::handle owner = nb::find(this);  // the views keep this object alive
  auto view = [owner](double* p, std::initializer_list<size_t> shape) {
    return nb::ndarray<nb::numpy, double>(p, shape.size(), shape.begin(), owner);
  };
  const size_t N = N_, m = static_cast<size_t>(Np_) * nr_ + nx_;
  ensure_matrices();
  d["H"] = view(cond_->H.data(), {N, N});
  d["g"] = view(cond_->g.data(), {N});
  d["C"] = view(cond_->C.data(), {m, N});
  d["l"] = view(lfull_.data(), {m});
  d["u"] = view(ufull_.data(), {m});
  d["lb"] = view(lb_.data(), {N});
  d["ub"] = view(ub_.data(), {N});
  d["warm"] = view(warm_.data(), {N});
  d["E_free"] = view(cond_->E.data(), {static_cast<size_t>(Np_), static_cast<size_t>(nx_)});
  d["x"] = view(xsol_.data(), {N});
  return d;
}

}  // namespace hp
