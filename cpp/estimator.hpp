// aprmpc.control.inertial_estimator.InertialEstimator.update, on the C++ side: RLS of a
// parameter block (payload point mass, or log-Cholesky links) with variable forgetting,
// then the polynomial bias filter on what the parameters leave, with the hand-over.
#pragma once
#include <memory>

#include "common.hpp"
#include "dynamics.hpp"

namespace hp {

struct CholeskyBody {  // aprmpc.model.inertial.CholeskyInertia
  double m_ref = 1, length = 1;
  RowMat J_to_pi;  // (10, 16)
  // (pi_b, dpi_b/dphi) of the 10 coordinates phi
  void parameters(const double* phi, double* pi, double* dpi /* 10x10 row-major */) const;
};

struct EstimatorSpec {
  int n = 0, p = 0, order = 1, hold_steps = 1, block = 0;  // block: 0 none, 1 payload, 2 bodies
  double Ts = 0.01, forget_slow = 1, forget_fast = 1, change_ratio = 25, floor_ratio = 4, a_fast = 0, a_slow = 0;
  bool has_bias = true;
  bool change_reset = false;  // reset the covariance to the prior at a detected change
  // the bias guard (InertialEstimator._watch): on, the accumulated excess that trips it
  // [samples], the average's factor and the squared swing; its unit per joint, the samples
  // within which a reversal counts and the reversals that trip it
  bool guard = false;
  int guard_steps = 1, guard_gap = 1, guard_reversals = 1;
  double guard_a = 0, guard_swing2 = 0;
  Vec guard_unit;
  std::vector<int> cols, rest;  // regressor columns of the adapted bodies / of the others
  Vec pi_all0, R_diag, p0_diag, bias_bound;
  RowMat F;  // (order x order)
  Vec L;     // (order)
  // payload block
  RowMat map;       // (10, p)
  Vec pi_nominal;   // (10)
  // body block: the bodies, the prior std of the coordinates and their box
  std::vector<CholeskyBody> bodies;
  Vec std, lo, hi;
};

class Estimator {
 public:
  Estimator(const EstimatorSpec& spec, PyObject* nominal_model);
  EstimatorSpec s;
  // state (InertialEstimator's attributes)
  Vec theta, pi, last_residual;
  RowMat P, dpi, bstate;                  // bstate: (order, n); row 0 is the bias
  double e_fast = 0, e_slow = 0;
  long updates = 0, changes = 0, hold = 0;
  RowMat guard;           // (6, n): InertialEstimator._guard's rows
  long tripped_at = -1;   // the update that switched the bias off (-1: on)
  // one update with the sample x0 -> x1 under tau (2n, 2n, n); sets last_residual (the
  // a-priori torque residual y - Y_S pi - b)
  void update(const double* x0, const double* x1, const double* tau);
  void refresh();  // pi, dpi of theta
  const double* bias() const { return bstate.data(); }
  bool has_block() const { return s.p > 0; }

 private:
  std::unique_ptr<Dynamics> dyn_;
  Vec q_, v_, a_, y_, known_, tmp_n_, pi_old_, rest_pi0_, sc_, col_, step_;
  std::vector<int> piv_;
  RowMat Yfull_, YS_, H_, PH_, S_, G_;
  double forgetting(const Vec& y);
  void watch();  // the bias guard's step with this update's bias
};

}  // namespace hp
