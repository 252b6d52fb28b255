// The plant's RK4 integration over one sample (aprmpc.sim.plant.Plant._rk4_rigid_py and
// _rk4_aug_py, the reference): the same arithmetic, one call per piece of a sample.
#pragma once
#include "common.hpp"
#include "dynamics.hpp"

namespace hp {

struct PlantSpec {
  Vec viscous, coulomb;         // (n) friction [N·m·s/rad], [N·m]
  double coulomb_eps = 1.0;     // [rad/s]
  RowMat amp, freq, phase;      // (n x K) multi-sine disturbance (K = 0: none)
  Vec lag_mask, lag_safe;       // (n) 1/0 and T (1 where no lag) [s]
  Vec elastic, K, D, Jm_safe;   // (n) 1/0, spring [N·m/rad], damper, motor inertia
};

class PlantRK4 {
 public:
  PlantRK4(PyObject* pin_model, PlantSpec spec);
  int nv() const { return n_; }
  // q, v (n) advanced in place over `length` [s] in `steps` RK4 steps under the torque tau
  void rigid(double t, double* q, double* v, const double* tau, double length, int steps);
  // y = [q, v, θ, θ̇, τ_a] (5n) in place; factor (n) or nullptr; delivered (n) += the
  // integral of the delivered actuator torque
  void aug(double t, double* y, const double* tau_cmd, const double* factor, const double* ext,
           double length, int steps, double* delivered);

 private:
  Dynamics dyn_;
  PlantSpec s_;
  int n_;
  bool friction_, lag_, elastic_;
  Vec tau_, q2_, v2_, q3_, v3_, q4_, v4_, a1_, a2_, a3_, a4_;
  Vec k_[4], o_[4], ytmp_, out_;
  void f(double t, const double* q, const double* v, const double* tau, double* a);
  void f_aug(double t, const Vec& y, const double* tau_cmd, const double* factor,
             const double* ext, Vec& dy, Vec& out);
};

}  // namespace hp
