#include "observer.hpp"

#include <cmath>

namespace hp {

namespace {
PlantSpec rigid_spec(int n) {
  PlantSpec s;
  s.viscous = Vec::Zero(n);
  s.coulomb = Vec::Zero(n);
  s.coulomb_eps = 1.0;
  s.amp = RowMat(0, 0);
  s.freq = RowMat(0, 0);
  s.phase = RowMat(0, 0);
  s.lag_mask = Vec::Zero(n);
  s.lag_safe = Vec::Ones(n);
  s.elastic = Vec::Zero(n);
  s.K = Vec::Zero(n);
  s.D = Vec::Zero(n);
  s.Jm_safe = Vec::Ones(n);
  return s;
}
}  // namespace

ObserverCore::ObserverCore(PyObject* pin_model, int n, int G, double Ts, int substeps,
                           double forget, const double* L, const double* Sinv)
    : rk_(pin_model, rigid_spec(n)), n_(n), G_(G), substeps_(substeps), Ts_(Ts),
      forget_(forget), L_(L, L + 4 * static_cast<size_t>(n) * (G + 1)),
      Sinv_(Sinv, Sinv + 3 * static_cast<size_t>(n) * G) {}

void ObserverCore::update(double* x, const double* y, const double* tau, double* N, long* idx,
                          const bool* skip) {
  const int n = n_, G = G_;
  rk_.rigid(0.0, x, x + n, tau, Ts_, substeps_);
  const size_t stride = static_cast<size_t>(n) * (G + 1);
  bool finite = true;
  for (int i = 0; i < n; ++i) {
    const bool held = skip && skip[i];
    const double nq = held ? 0.0 : y[i] - x[i], nv = held ? 0.0 : y[n + i] - x[n + i];
    double* Ni = N + 3 * i;
    const double p[3] = {held ? Ni[0] : nq * nq, held ? Ni[1] : nq * nv,
                         held ? Ni[2] : nv * nv};
    for (int c = 0; c < 3; ++c) Ni[c] += forget_ * (p[c] - Ni[c]);
    long count = 0;  // NIS falls with σ_a: the entries too small to explain N
    const double* S = Sinv_.data() + 3 * static_cast<size_t>(i) * G;
    for (int g = 0; g < G; ++g, S += 3)
      if (S[0] * Ni[0] + S[1] * Ni[1] + S[2] * Ni[2] > 2.0) ++count;
    idx[i] = count;
    const size_t j = static_cast<size_t>(i) * (G + 1) + count;
    const double lqq = L_[j], lqv = L_[stride + j], lvq = L_[2 * stride + j],
                 lvv = L_[3 * stride + j];
    x[i] += lqq * nq + lqv * nv;
    x[n + i] += lvq * nq + lvv * nv;
    finite = finite && std::isfinite(x[i]) && std::isfinite(x[n + i]);
  }
  if (!finite)
    for (int k = 0; k < 2 * n; ++k) x[k] = y[k];
}

}  // namespace hp
