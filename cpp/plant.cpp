#include "plant.hpp"

#include <stdexcept>

namespace hp {

PlantRK4::PlantRK4(PyObject* pin_model, PlantSpec spec)
    : dyn_(pin_model), s_(std::move(spec)), n_(dyn_.nv()) {
  const int n = n_;
  auto check = [n](const Vec& v, const char* name) {
    if (v.size() != n) throw std::invalid_argument(std::string(name) + ": wrong size");
  };
  check(s_.viscous, "viscous");
  check(s_.coulomb, "coulomb");
  check(s_.lag_mask, "lag_mask");
  check(s_.lag_safe, "lag_safe");
  check(s_.elastic, "elastic");
  check(s_.K, "K");
  check(s_.D, "D");
  check(s_.Jm_safe, "Jm_safe");
  if (s_.amp.rows() != (s_.amp.cols() ? n : s_.amp.rows()) || s_.freq.rows() != s_.amp.rows() ||
      s_.freq.cols() != s_.amp.cols() || s_.phase.rows() != s_.amp.rows() ||
      s_.phase.cols() != s_.amp.cols())
    throw std::invalid_argument("disturbance: amplitude, frequency, phase must be (n, K)");
  friction_ = (s_.viscous.array() != 0).any() || (s_.coulomb.array() != 0).any();
  lag_ = (s_.lag_mask.array() != 0).any();
  elastic_ = (s_.elastic.array() != 0).any();
  for (Vec* v : {&tau_, &q2_, &v2_, &q3_, &v3_, &q4_, &v4_, &a1_, &a2_, &a3_, &a4_, &out_})
    v->setZero(n);
  for (int i = 0; i < 4; ++i) {
    k_[i].setZero(5 * n);
    o_[i].setZero(n);
  }
  ytmp_.setZero(5 * n);
}

// _f: the disturbance and friction added to the torque, then ABA
void PlantRK4::f(double t, const double* q, const double* v, const double* tau, double* a) {
  const int n = n_;
  CMapV vv(v, n);
  tau_ = CMapV(tau, n);
  const long K = s_.amp.cols();
  if (K) {
    for (int i = 0; i < n; ++i) {
      double w = 0.0;
      for (long k = 0; k < K; ++k) w += s_.amp(i, k) * std::sin(s_.freq(i, k) * t + s_.phase(i, k));
      tau_[i] += w;
    }
  }
  if (friction_) {
    for (int i = 0; i < n; ++i)
      tau_[i] = tau_[i] - s_.viscous[i] * vv[i] - s_.coulomb[i] * std::tanh(vv[i] / s_.coulomb_eps);
  }
  dyn_.aba(q, v, tau_.data(), a);
}

void PlantRK4::rigid(double t, double* q, double* v, const double* tau, double length,
                     int steps) {
  const int n = n_;
  MapV Q(q, n), V(v, n);
  const double h = length / steps;
  for (int s = 0; s < steps; ++s) {
    f(t, q, v, tau, a1_.data());
    q2_ = Q + 0.5 * h * V;
    v2_ = V + 0.5 * h * a1_;
    f(t + 0.5 * h, q2_.data(), v2_.data(), tau, a2_.data());
    q3_ = Q + 0.5 * h * v2_;
    v3_ = V + 0.5 * h * a2_;
    f(t + 0.5 * h, q3_.data(), v3_.data(), tau, a3_.data());
    q4_ = Q + h * v3_;
    v4_ = V + h * a3_;
    f(t + h, q4_.data(), v4_.data(), tau, a4_.data());
    Q = Q + (h / 6.0) * (V + 2.0 * v2_ + 2.0 * v3_ + v4_);
    V = V + (h / 6.0) * (a1_ + 2.0 * a2_ + 2.0 * a3_ + a4_);
    t += h;
  }
}

// _f_aug: derivative of y = [q, v, θ, θ̇, τ_a] and the delivered actuator torque
void PlantRK4::f_aug(double t, const Vec& y, const double* tau_cmd, const double* factor,
                     const double* ext, Vec& dy, Vec& out) {
  const int n = n_;
  const double* q = y.data();
  const double* v = y.data() + n;
  for (int i = 0; i < n; ++i) {
    const double ta = y[4 * n + i];
    if (lag_ && s_.lag_mask[i] != 0) {
      out[i] = ta;
      dy[4 * n + i] = (tau_cmd[i] - ta) / s_.lag_safe[i];
    } else {
      out[i] = tau_cmd[i];
      dy[4 * n + i] = 0.0;
    }
    if (factor) out[i] = out[i] * factor[i];
  }
  Vec& link = out_;
  for (int i = 0; i < n; ++i) {
    if (elastic_ && s_.elastic[i] != 0) {
      const double ts = s_.K[i] * (y[2 * n + i] - q[i]) + s_.D[i] * (y[3 * n + i] - v[i]);
      link[i] = ts;
      dy[3 * n + i] = (out[i] - ts) / s_.Jm_safe[i];
    } else {
      link[i] = out[i];
      dy[3 * n + i] = 0.0;
    }
    link[i] += ext[i];
  }
  dy.segment(0, n) = y.segment(n, n);
  dy.segment(2 * n, n) = y.segment(3 * n, n);
  f(t, q, v, link.data(), dy.data() + n);
}

void PlantRK4::aug(double t, double* y, const double* tau_cmd, const double* factor,
                   const double* ext, double length, int steps, double* delivered) {
  const int n = n_;
  MapV Y(y, 5 * n), del(delivered, n);
  const double h = length / steps;
  Vec y0(Y);
  for (int s = 0; s < steps; ++s) {
    f_aug(t, y0, tau_cmd, factor, ext, k_[0], o_[0]);
    ytmp_ = y0 + 0.5 * h * k_[0];
    f_aug(t + 0.5 * h, ytmp_, tau_cmd, factor, ext, k_[1], o_[1]);
    ytmp_ = y0 + 0.5 * h * k_[1];
    f_aug(t + 0.5 * h, ytmp_, tau_cmd, factor, ext, k_[2], o_[2]);
    ytmp_ = y0 + h * k_[2];
    f_aug(t + h, ytmp_, tau_cmd, factor, ext, k_[3], o_[3]);
    y0 = y0 + (h / 6.0) * (k_[0] + 2.0 * k_[1] + 2.0 * k_[2] + k_[3]);
    del += (h / 6.0) * (o_[0] + 2.0 * o_[1] + 2.0 * o_[2] + o_[3]);
    t += h;
  }
  Y = y0;
}

}  // namespace hp
