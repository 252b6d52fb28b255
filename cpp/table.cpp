// The model table of aprmpc.control.model_table.ModelTable, filled from C++ into the Python
// object's own numpy arrays: ensure(), _compute() (one row per reference sample) and the
// controller's _check_row(), _feedforward(), _push_estimate().
#include <algorithm>

#include "hotpath.hpp"
#include "pyutil.hpp"

namespace hp {

namespace {
template <class T>
T fetch(PyObject* table, const char* attr) {
  nb::object o = nb::steal(PyObject_GetAttrString(table, attr));
  if (!o.is_valid()) throw nb::python_error();
  return nb::cast<T>(o);
}
}  // namespace

void Hotpath::bind_table() {
  PyObject* t = table_.ptr();
  tab_.xr = fetch<Arr>(t, "xr");
  tab_.acc = fetch<Arr>(t, "acc");
  tab_.u = fetch<Arr>(t, "u");
  tab_.tau_rest = fetch<Arr>(t, "tau_rest");
  tab_.Y = fetch<Arr>(t, "Y");
  tab_.A = fetch<Arr>(t, "A");
  tab_.B = fetch<Arr>(t, "B");
  tab_.D = fetch<Arr>(t, "D");
  tab_.K = fetch<Arr>(t, "K");
  tab_.v_term = fetch<Arr>(t, "v_term");
  tab_.D_res = fetch<Arr>(t, "D_res");
  tab_.u_tight = fetch<Arr>(t, "u_tight");
  tab_.delta_A = fetch<Arr>(t, "delta_A");
  tab_.delta_B = fetch<Arr>(t, "delta_B");
  tab_.a_eff = fetch<Arr>(t, "a_eff");
  tab_.Minv = fetch<Arr>(t, "Minv");
  tab_.term_ok = fetch<BoolArr>(t, "term_ok");
  tab_.cap = fetch<long>(t, "cap");
  const long cap = tab_.cap;
  const long n = n_, nx = nx_;
  const bool shapes_ok =
      static_cast<long>(tab_.xr.size()) == cap * nx && static_cast<long>(tab_.A.size()) == cap * nx * nx &&
      static_cast<long>(tab_.B.size()) == cap * nx * n && static_cast<long>(tab_.K.size()) == cap * n * nx &&
      static_cast<long>(tab_.Y.size()) == cap * n * pc_ &&
      static_cast<long>(tab_.u_tight.size()) == cap * (Np_ + 2) * n &&
      static_cast<long>(tab_.term_ok.size()) == cap;
  if (!shapes_ok) throw std::invalid_argument("hot path: model table arrays of unexpected shape");
}

void Hotpath::read_table_scalars() {
  const auto& N = py::names();
  PyObject* t = table_.ptr();
  base_ = py::get_long(t, N.base);
  end_ = py::get_long(t, N.end);
  ref_end_ = py::get_long(t, N.ref_end);
  if (py::get_long(t, N.cap) != tab_.cap) bind_table();  // reallocated by ModelTable._slide
}

void Hotpath::set_end(long end) {
  if (end != end_) {
    end_ = end;
    py::set_long(table_.ptr(), py::names().end, end);
  }
}

long Hotpath::ensure(long k) {
  // ModelTable.ensure: prepare (slide, sample the reference: Python, rarely) then the rows
  const long last = k + Np_;
  if (k < base_ || last + 2 + block_ - base_ > tab_.cap || last + 2 > ref_end_) {
    nb::object r = nb::steal(PyObject_CallMethodOneArg(table_.ptr(), py::names().prepare,
                                                       nb::int_(k).ptr()));
    if (!r.is_valid()) throw nb::python_error();
    read_table_scalars();
  }
  const long first = std::max(end_, k);
  for (long m = first; m <= last; ++m) compute_row(m);
  const long done = last + 1 > first ? last + 1 - first : 0;
  if (done) {
    const auto& N = py::names();
    py::set_long(table_.ptr(), N.computed, py::get_long(table_.ptr(), N.computed) + done);
  }
  set_end(std::max(end_, last + 1));
  return done;
}

void Hotpath::compute_row_py(long m) {
  read_table_scalars();
  if (m < base_ || m + 1 >= ref_end_) throw std::out_of_range("row outside the sampled table");
  compute_row(m);
}

void Hotpath::compute_row(long m) {
  // ModelTable._compute(m): the row (RowKernel), the tube's input terms, the checks
  const int n = n_, nx = nx_;
  const long r = m - base_;
  RowOut o{tab_.u.data() + r * n,           tab_.tau_rest.data() + r * n,
           tab_.Y.data() + r * n * pc_,     tab_.A.data() + r * nx * nx,
           tab_.B.data() + r * nx * n,      tab_.D.data() + r * nx,
           tab_.K.data() + r * n * nx,      tab_.v_term.data() + r * n,
           tab_.D_res.data() + r * nx,      tab_.delta_A.data() + r * nx * nx,
           tab_.delta_B.data() + r * nx,    tab_.a_eff.data() + r * n,
           tab_.Minv.data() + r * n * n};
  rowk_->compute(tab_.xr.data() + r * nx, tab_.acc.data() + r * n, o);
  if (tube_) input_terms(CMapM(o.K, n, nx), tab_.u_tight.data() + r * (Np_ + 2) * n);
  check_row(r);
}

void Hotpath::input_terms(const CMapM& K, double* out_p) {
  // TubeTerms.input_terms(K, Np): T_i = Abar^i Btilde = [alpha_i I; beta_i I]
  const int n = n_, nx = nx_, Np = Np_;
  for (int u = 0; u < n; ++u) out_p[u] = 0.0;
  tube_input_sums(static_cast<int>(tube_alpha_.size()), n, tube_alpha_.data(), tube_beta_.data(),
                  K.data(), nx, a_eff_cert_.data(), Np, out_p);
  V_.right(n, K, w_nnx_);
  for (int uu = 0; uu < n; ++uu) {
    double t = 0.0;
    for (int c = 0; c < nx; ++c) t += std::abs(w_nnx_(uu, c)) * tube_tail_[c];
    out_p[(Np + 1) * n + uu] += t / (1.0 - tube_lam_);
  }
}

void Hotpath::check_row(long r) {
  // RobustAdaptiveMPC._check_row(r)
  const int n = n_, nx = nx_, Np = Np_;
  const double* dA = tab_.delta_A.data() + r * nx * nx;
  const double* dB = tab_.delta_B.data() + r * nx;
  const double* ae = tab_.a_eff.data() + r * n;
  bool violated = false;
  for (int i = 0; i < nx * nx; ++i) violated |= dA[i] > delta_A_cert_.data()[i];
  for (int i = 0; i < nx; ++i) violated |= dB[i] > delta_B_cert_[i];
  for (int i = 0; i < n; ++i) violated |= ae[i] > a_eff_cert_[i];
  if (violated) py::incr(ctrl_.ptr(), py::names().certificate_violations);
  if (!terminal_) return;
  const CMapM K(tab_.K.data() + r * n * nx, n, nx);
  V_.right(n, K, w_nnx_);
  const double* u = tab_.u.data() + r * n;
  const double* vt = tab_.v_term.data() + r * n;
  const double* ut = tab_.u_tight.data() + (r * (Np + 2) + Np) * n;
  const double* xr = tab_.xr.data() + r * nx;
  bool ok = true;
  for (int i = 0; i < n && ok; ++i) {
    double ke = 0.0, kb = 0.0;
    for (int c = 0; c < nx; ++c) {
      const double kv = std::abs(w_nnx_(i, c));
      ke += kv * eps_[c];
      kb += kv * beta_[c];
    }
    const double tight = (((tau_max_[i] - std::abs(u[i] + vt[i])) - ut[i]) - ke) - bias_term_check_[i];
    ok = kb <= tight;
  }
  for (int i = 0; i < n && ok; ++i) {
    const double room_q = std::min((x_hi_[i] - hN_[i]) - xr[i], (xr[i] - x_lo_[i]) - hN_[i]);
    const double room_v = (x_hi_[n + i] - std::abs(xr[n + i])) - hN_[n + i];
    ok = extent_[i] <= room_q && extent_[n + i] <= room_v;
  }
  if (ok) {
    const double* Dr = tab_.D_res.data() + r * nx;
    for (int i = 0; i < n && ok; ++i) {
      const double z0 = Vinv_.a00 * Dr[i] + Vinv_.a01 * Dr[n + i];
      const double z1 = Vinv_.a10 * Dr[i] + Vinv_.a11 * Dr[n + i];
      ok = std::abs(z0) <= d_cap_[i] && std::abs(z1) <= d_cap_[n + i];
    }
  }
  for (int i = 0; i < n && ok; ++i) {
    if (!(brake_c_[i] > 0)) continue;
    const double s_r = xr[n + i] + brake_c_[i] * xr[i];
    const double ext = brake_c_[i] * extent_[i] + extent_[n + i];
    ok = (s_r - ext >= rows_lo_(Np - 1, nx + i)) && (s_r + ext <= rows_hi_(Np - 1, nx + i));
  }
  tab_.term_ok.data()[r] = ok;
}

void Hotpath::feedforward(long r0) {
  // RobustAdaptiveMPC._feedforward(rows): u_ff of the rows with the current estimate
  const int n = n_, Np = Np_;
  double* U = Uff_.data();
  for (int j = 0; j < Np; ++j) {
    const long r = r0 + j;
    double* uj = U + j * n;
    if (inertial_ && adapt_) {
      const double* tr = tab_.tau_rest.data() + r * n;
      const double* Y = tab_.Y.data() + r * n * pc_;
      const double* pi = est_->pi.data();
      for (int i = 0; i < n; ++i) {
        double acc = 0.0;
        for (int k = 0; k < pc_; ++k) acc += Y[i * pc_ + k] * pi[k];
        uj[i] = tr[i] + acc;
      }
    } else {
      const double* u = tab_.u.data() + r * n;
      for (int i = 0; i < n; ++i) uj[i] = u[i];
    }
  }
  if (inertial_ && has_bias_) {  // InertialEstimator.bias_ahead(bias_dt)
    const RowMat& st = est_->bstate;
    const int order = static_cast<int>(st.rows());
    for (int j = 0; j < Np; ++j) {
      for (int i = 0; i < n; ++i) {
        double b = st(0, i);
        if (order > 1) b += bias_tau_[j] * st(1, i);
        if (order > 2) b += bias_tau2_[j] * st(2, i);
        U[j * n + i] += b;
      }
    }
  }
}

void Hotpath::push_estimate(long k) {
  // RobustAdaptiveMPC._push_estimate(k)
  const Vec& pi = est_->pi;
  double worst = 0.0;
  for (long i = 0; i < pi.size(); ++i)
    worst = std::max(worst, std::abs(pi[i] - pi_tab_[i]) / pi_scale_[i]);
  if (worst > refresh_tol_) {
    for (size_t b = 0; b < adapt_ids_.size(); ++b)
      dyn_->set_parameters(adapt_ids_[b], pi.data() + 10 * b);
    set_end(std::min(end_, std::max(k, base_)));  // ModelTable.invalidate(k)
    pi_tab_ = pi;
  }
}

void Hotpath::estimator_update(nb::handle x0, nb::handle x1, nb::handle tau) {
  if (!est_) throw std::invalid_argument("this controller has no inertial estimator");
  Vec a(nx_), b(nx_), t(n_);
  using CA = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
  a = CMapV(nb::cast<CA>(x0).data(), nx_);
  b = CMapV(nb::cast<CA>(x1).data(), nx_);
  t = CMapV(nb::cast<CA>(tau).data(), n_);
  est_->update(a.data(), b.data(), t.data());
  mirror_estimator();
}

}  // namespace hp
