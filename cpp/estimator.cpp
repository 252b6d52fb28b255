#include "estimator.hpp"

#include <algorithm>

namespace hp {

namespace {
constexpr int LOWER[6][2] = {{1, 0}, {2, 0}, {2, 1}, {3, 0}, {3, 1}, {3, 2}};
}

void CholeskyBody::parameters(const double* phi, double* pi, double* dpi) const {
  using M4 = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
  M4 L = M4::Zero();
  for (int i = 0; i < 4; ++i) L(i, i) = std::exp(phi[i]);
  for (int k = 0; k < 6; ++k) L(LOWER[k][0], LOWER[k][1]) = phi[4 + k];
  const double ell = length;
  M4 Tinv = M4::Zero();
  Tinv.diagonal() << ell, ell, ell, 1.0;
  const M4 S = m_ref * Tinv;
  const M4 J = S * (L * L.transpose()) * Tinv;
  Eigen::Map<const Eigen::Matrix<double, 16, 1>> Jv(J.data());
  Eigen::Map<Eigen::Matrix<double, 10, 1>> pi_out(pi);
  pi_out = J_to_pi * Jv;
  Eigen::Map<Eigen::Matrix<double, 10, 10, Eigen::RowMajor>> D(dpi);
  const M4 LtT = L.transpose() * Tinv;
  for (int k = 0; k < 10; ++k) {
    M4 dL = M4::Zero();
    if (k < 4)
      dL(k, k) = L(k, k);
    else
      dL(LOWER[k - 4][0], LOWER[k - 4][1]) = 1.0;
    M4 dJ = S * dL * LtT;
    const M4 dJs = dJ + dJ.transpose();
    Eigen::Map<const Eigen::Matrix<double, 16, 1>> dv(dJs.data());
    D.col(k) = J_to_pi * dv;
  }
}

Estimator::Estimator(const EstimatorSpec& spec, PyObject* nominal_model)
    : s(spec), dyn_(std::make_unique<Dynamics>(nominal_model)) {
  const int n = s.n, p = s.p;
  const int nall = 10 * dyn_->nbodies();
  q_.resize(n); v_.resize(n); a_.resize(n); y_.resize(n); known_.resize(n); tmp_n_.resize(n);
  last_residual = Vec::Zero(n);
  Yfull_.resize(n, nall);
  YS_.resize(n, static_cast<int>(s.cols.size()));
  H_.resize(n, p); PH_.resize(p, n); S_.resize(n, n); G_.resize(p, n);
  rest_pi0_.resize(static_cast<int>(s.rest.size()));
  piv_.assign(n, 0);
  sc_ = Vec::Ones(p);
  step_ = Vec::Zero(p);
  col_ = Vec::Zero(s.order);
  guard = RowMat::Zero(6, n);
  for (size_t j = 0; j < s.rest.size(); ++j) rest_pi0_[j] = s.pi_all0[s.rest[j]];
  theta = Vec::Zero(p);
  P = RowMat::Zero(p, p);
  bstate = RowMat::Zero(s.order, n);
  pi = Vec::Zero(static_cast<int>(s.cols.size()));
  dpi = RowMat::Zero(static_cast<int>(s.cols.size()), p);
}

void Estimator::refresh() {
  if (s.block == 1) {
    pi = s.pi_nominal;
    pi.noalias() += s.map * theta;
    dpi = s.map;
  } else if (s.block == 2) {
    for (size_t b = 0; b < s.bodies.size(); ++b) {
      Eigen::Matrix<double, 10, 10, Eigen::RowMajor> D;
      s.bodies[b].parameters(theta.data() + 10 * b, pi.data() + 10 * b, D.data());
      dpi.block(10 * b, 10 * b, 10, 10) = D;
    }
  }
}

double Estimator::forgetting(const Vec& y) {
  const int n = s.n;
  double e = 0.0;
  for (int i = 0; i < n; ++i) e += y[i] * (y[i] / s.R_diag[i]);
  e /= n;
  e_fast += s.a_fast * (e - e_fast);
  if (updates > 20 && e_fast > s.change_ratio * e_slow) {
    if (hold == 0) {
      changes += 1;
      if (s.change_reset) {  // covariance resetting: back to the prior P0
        P.setZero();
        for (int i = 0; i < s.p; ++i) P(i, i) = s.p0_diag[i];
      }
    }
    hold = std::max<long>(1, s.hold_steps);
  } else {
    e_slow += updates > 0 ? s.a_slow * (e - e_slow) : e;
    e_slow = std::min(e_slow, s.floor_ratio * e_fast);
  }
  if (hold > 0) {
    hold -= 1;
    return s.forget_fast;
  }
  return s.forget_slow;
}

void Estimator::update(const double* x0, const double* x1, const double* tau) {
  const int n = s.n, p = s.p;
  const int pc = static_cast<int>(s.cols.size());
  for (int i = 0; i < n; ++i) {
    q_[i] = 0.5 * (x0[i] + x1[i]);
    v_[i] = 0.5 * (x0[n + i] + x1[n + i]);
    a_[i] = (x1[n + i] - x0[n + i]) / s.Ts;
  }
  dyn_->regressor(q_.data(), v_.data(), a_.data(), Yfull_.data());
  const long ldy = Yfull_.cols();
  const double* Yf = Yfull_.data();
  // known = Y[:, rest] @ pi_all0[rest]; y = tau - known (- Y_S pi)
  for (int i = 0; i < n; ++i) {
    double acc = 0.0;
    for (size_t j = 0; j < s.rest.size(); ++j) acc += Yf[i * ldy + s.rest[j]] * rest_pi0_[j];
    known_[i] = acc;
    y_[i] = tau[i] - acc;
  }
  double* YS = YS_.data();
  if (p) {
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < pc; ++j) YS[i * pc + j] = Yf[i * ldy + s.cols[j]];
    for (int i = 0; i < n; ++i) {
      double acc = 0.0;
      for (int j = 0; j < pc; ++j) acc += YS[i * pc + j] * pi[j];
      y_[i] -= acc;
    }
  }
  double* b = bstate.data();  // row 0: the bias
  const bool bias_on = s.has_bias && tripped_at < 0;  // InertialEstimator.bias_active
  bool held = false;  // a detected change holds the bias (change_reset)
  for (int i = 0; i < n; ++i) last_residual[i] = y_[i] - b[i];
  if (p) {
    double* H = H_.data();
    double* PH = PH_.data();
    double* S = S_.data();
    double* G = G_.data();  // holds G^T (n x p) while solving
    gemm_nn(n, pc, p, YS, pc, dpi.data(), p, H, p);                 // H = Y_S dpi   (n x p)
    for (int i = 0; i < p; ++i)                                      // PH = P H'     (p x n)
      for (int j = 0; j < n; ++j) {
        double acc = 0.0;
        for (int k = 0; k < p; ++k) acc += P(i, k) * H[j * p + k];
        PH[i * n + j] = acc;
      }
    gemm_nn(n, p, n, H, p, PH, n, S, n);                             // S = H PH + R
    for (int i = 0; i < n; ++i) S[i * n + i] += s.R_diag[i];
    for (int i = 0; i < n; ++i)                                      // G' = solve(S, PH')
      for (int j = 0; j < p; ++j) G[i * p + j] = PH[j * n + i];
    lu_factor(n, S, piv_.data());
    lu_solve(n, S, piv_.data(), G, p, p);
    for (int j = 0; j < p; ++j) {                                    // step = G y
      double acc = 0.0;
      for (int i = 0; i < n; ++i) acc += G[i * p + j] * y_[i];
      step_[j] = acc;
    }
    if (s.block == 2) {  // trust region of the extended RLS: <= 0.1 std per coordinate
      double over = 0.0;
      for (int j = 0; j < p; ++j) over = std::max(over, std::abs(step_[j]) / s.std[j]);
      if (over > 0.1)
        for (int j = 0; j < p; ++j) step_[j] *= 0.1 / over;
    }
    theta += step_;
    for (int a = 0; a < p; ++a)                                      // P -= G PH'
      for (int c = 0; c < p; ++c) {
        double acc = 0.0;
        for (int i = 0; i < n; ++i) acc += G[i * p + a] * PH[c * n + i];
        P(a, c) -= acc;
      }
    P *= forgetting(y_);
    // covariance resetting: the bias stays as it was while the parameters take the change
    // alone (no hand-over, no filter step)
    held = s.change_reset && hold > 0;
    bool over = false;
    for (int i = 0; i < p; ++i) {
      const double d = P(i, i);
      sc_[i] = 1.0;
      if (d > s.p0_diag[i]) {
        over = true;
        sc_[i] = std::sqrt(s.p0_diag[i] / std::max(d, 1e-300));
      }
    }
    if (over)
      for (int i = 0; i < p; ++i)
        for (int j = 0; j < p; ++j) P(i, j) *= sc_[i] * sc_[j];
    for (int i = 0; i < p; ++i)
      for (int j = i; j < p; ++j) {
        const double v = 0.5 * (P(i, j) + P(j, i));
        P(i, j) = v;
        P(j, i) = v;
      }
    if (s.block == 1 && theta[0] < 0.0) theta.setZero();  // PayloadBlock.constrain
    if (s.block == 2)                                     // BodyBlock.constrain: the box
      for (int j = 0; j < p; ++j) theta[j] = std::min(std::max(theta[j], s.lo[j]), s.hi[j]);
    pi_old_ = pi;
    refresh();
    for (int i = 0; i < n; ++i) {
      double acc = 0.0, dacc = 0.0;
      for (int j = 0; j < pc; ++j) {
        acc += YS[i * pc + j] * pi[j];
        dacc += YS[i * pc + j] * (pi[j] - pi_old_[j]);
      }
      y_[i] = (tau[i] - known_[i]) - acc;
      if (bias_on && !held) b[i] -= dacc;  // the hand-over: what the parameters now explain
    }
  }
  if (bias_on && !held) {
    const int o = s.order;
    for (int c = 0; c < n; ++c) {  // st = F st, at the middle of this sample
      for (int r = 0; r < o; ++r) {
        double acc = 0.0;
        for (int k = 0; k < o; ++k) acc += s.F(r, k) * bstate(k, c);
        col_[r] = acc;
      }
      for (int r = 0; r < o; ++r) bstate(r, c) = col_[r];
    }
    for (int i = 0; i < n; ++i) {
      const double e = y_[i] - bstate(0, i);
      for (int r = 0; r < o; ++r) bstate(r, i) += s.L[r] * e;
      bstate(0, i) = std::min(std::max(bstate(0, i), -s.bias_bound[i]), s.bias_bound[i]);
    }
  }
  if (bias_on && s.guard) watch();
  updates += 1;
}

void Estimator::watch() {  // InertialEstimator._watch
  const int n = s.n;
  bool trip = false;
  for (int i = 0; i < n; ++i) {
    const double b = bstate(0, i), unit = s.guard_unit[i];
    const double x = (b - guard(2, i)) / std::max(s.bias_bound[i], 1e-300);
    guard(2, i) = b;
    guard(0, i) += s.guard_a * (x * x - guard(0, i));
    guard(1, i) = std::max(0.0, guard(1, i) + guard(0, i) / s.guard_swing2 - 1.0);
    const double end = (b >= unit ? 1.0 : 0.0) - (b <= -unit ? 1.0 : 0.0);
    if (end != 0.0 && end != guard(3, i)) {  // arrived at the other end
      const bool fast = guard(3, i) != 0.0 && updates - guard(4, i) <= s.guard_gap;
      guard(5, i) = fast ? guard(5, i) + 1.0 : 0.0;
      guard(3, i) = end;
      guard(4, i) = static_cast<double>(updates);
    }
    if (guard(1, i) >= s.guard_steps || guard(5, i) >= s.guard_reversals) trip = true;
  }
  if (trip) {
    tripped_at = updates;
    bstate.setZero();
  }
}

}  // namespace hp
