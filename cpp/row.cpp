#include "row.hpp"

#include <algorithm>

namespace hp {

RowKernel::RowKernel(Dynamics* dyn, RowSpec spec)
    : dyn_(dyn), s_(std::move(spec)), n_(s_.n), nx_(2 * s_.n),
      pc_(static_cast<int>(s_.table_cols.size())), zoh_(s_.n, s_.Ts) {
  const int n = n_, nx = nx_;
  if (dyn_->nv() != n) throw std::invalid_argument("row kernel: nv mismatch");
  Aq_ = RowMat::Zero(n, n);
  Av_ = RowMat::Zero(n, n);
  Minv_ = RowMat::Zero(n, n);
  Yfull_ = RowMat::Zero(n, 10 * dyn_->nbodies());
  nxnx_ = RowMat::Zero(nx, nx);
  nxnx2_ = RowMat::Zero(nx, nx);
  nn_ = RowMat::Zero(n, n);
  nxn_ = RowMat::Zero(nx, n);
  lu_ = RowMat::Zero(n, n);
  params_ = Vec::Zero(pc_);
  c_ = Vec::Zero(nx);
  d_ = Vec::Zero(nx);
  xm_ = Vec::Zero(nx);
  am_ = Vec::Zero(n);
  piv_.assign(n, 0);
}

void RowKernel::compute(const double* xr, const double* acc, const RowOut& o) {
  // ModelTable._compute(m)
  const int n = n_, nx = nx_;
  const double Ts = s_.Ts;
  // everything at the middle of the sample along the reference (x_mid, a_mid)
  double* xm = xm_.data();
  double* am = am_.data();
  for (int i = 0; i < nx; ++i) xm[i] = 0.5 * (xr[i] + xr[nx + i]);
  for (int i = 0; i < n; ++i) am[i] = 0.5 * (acc[i] + acc[n + i]);
  const double* q = xm;
  const double* v = xm + n;
  const double* a = am;
  double* u = o.u;
  dyn_->rnea(q, v, a, u);
  double* tau_rest = o.tau_rest;
  for (int i = 0; i < n; ++i) tau_rest[i] = u[i];
  if (pc_) {  // Y of the adapted bodies; tau_rest = u - Y pi(model)
    dyn_->regressor(q, v, a, Yfull_.data());
    double* Y = o.Y;
    const long ldy = Yfull_.cols();
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < pc_; ++j) Y[i * pc_ + j] = Yfull_.data()[i * ldy + s_.table_cols[j]];
    for (size_t b = 0; b < s_.table_joints.size(); ++b)
      dyn_->get_parameters(s_.table_joints[b], params_.data() + 10 * b);
    for (int i = 0; i < n; ++i) {
      double ac = 0.0;
      for (int j = 0; j < pc_; ++j) ac += Y[i * pc_ + j] * params_[j];
      tau_rest[i] = u[i] - ac;
    }
  }
  double *Aq = Aq_.data(), *Av = Av_.data(), *Mi = Minv_.data();
  dyn_->aba_derivatives(q, v, u, Aq, Av, Mi);
  // c = [v; a] - A_l x_mid - B_l u (its position part is exactly zero)
  double* c = c_.data();
  for (int i = 0; i < n; ++i) {
    double ax = 0.0, bu = 0.0;
    for (int j = 0; j < n; ++j) ax += Aq[i * n + j] * q[j];
    for (int j = 0; j < n; ++j) ax += Av[i * n + j] * v[j];
    for (int j = 0; j < n; ++j) bu += Mi[i * n + j] * u[j];
    c[i] = v[i] - v[i];
    c[n + i] = (a[i] - ax) - bu;
  }
  double* A = o.A;
  double* B = o.B;
  double* dv = d_.data();
  zoh_(Aq_, Av_, Minv_, c_, A, B, dv);
  std::copy(Mi, Mi + n * n, o.Minv);
  // D = A x_r + B u + d - x_r(next)
  double* D = o.D;
  for (int i = 0; i < nx; ++i) {
    double s1 = 0.0, s2 = 0.0;
    for (int j = 0; j < nx; ++j) s1 += A[i * nx + j] * xr[j];
    for (int j = 0; j < n; ++j) s2 += B[i * n + j] * u[j];
    D[i] = ((s1 + s2) + dv[i]) - xr[nx + i];
  }
  // K = solve(B_v, Av_target - A_v), v_term = -solve(B_v, D_v), D' = D + B v_term
  double* lu = lu_.data();
  std::copy(B + n * n, B + nx * n, lu);
  lu_factor(n, lu, piv_.data());
  double* K = o.K;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < nx; ++j) K[i * nx + j] = s_.Av_target(i, j) - A[(n + i) * nx + j];
  lu_solve(n, lu, piv_.data(), K, nx, nx);
  double* vt = o.v_term;
  for (int i = 0; i < n; ++i) vt[i] = D[n + i];
  lu_solve(n, lu, piv_.data(), vt, 1, 1);
  for (int i = 0; i < n; ++i) vt[i] = -vt[i];
  double* Dres = o.D_res;
  for (int i = 0; i < nx; ++i) {
    double s1 = 0.0;
    for (int j = 0; j < n; ++j) s1 += B[i * n + j] * vt[j];
    Dres[i] = D[i] + s1;
  }
  // certificate: |V^-1 (A + B K - A_bar) V|
  double* M = nxnx_.data();
  for (int i = 0; i < nx * nx; ++i) M[i] = A[i] - s_.A_bar.data()[i];
  gemm_nn(nx, n, nx, B, n, K, nx, M, nx, true);
  s_.Vinv.left(n, nxnx_, nxnx2_);
  s_.V.right(n, nxnx2_, nxnx_);
  double* dA = o.delta_A;
  for (int i = 0; i < nx * nx; ++i) dA[i] = std::abs(M[i]);
  // Bt = B M (M = inverse of Minv); a_eff = |Bt_v / Ts| a_bar; delta_B = |V^-1 [Bt_q - Ts/2 Bt_v; 0]| a_bar
  double* Mm = nn_.data();
  std::copy(Mi, Mi + n * n, lu);
  lu_factor(n, lu, piv_.data());
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) Mm[i * n + j] = i == j ? 1.0 : 0.0;
  lu_solve(n, lu, piv_.data(), Mm, n, n);
  double* Bt = nxn_.data();
  gemm_nn(nx, n, n, B, n, Mm, n, Bt, n);
  double* ae = o.a_eff;
  double* dB = o.delta_B;
  const double hts = 0.5 * Ts;
  const Vec& a_bar = s_.a_bar;
  for (int i = 0; i < n; ++i) {
    double sa = 0.0, s0 = 0.0, s1 = 0.0;
    for (int j = 0; j < n; ++j) {
      sa += std::abs(Bt[(n + i) * n + j] / Ts) * a_bar[j];
      const double res = Bt[i * n + j] - hts * Bt[(n + i) * n + j];
      s0 += std::abs(s_.Vinv.a00 * res) * a_bar[j];
      s1 += std::abs(s_.Vinv.a10 * res) * a_bar[j];
    }
    ae[i] = sa;
    dB[i] = s0;
    dB[n + i] = s1;
  }
}

}  // namespace hp
