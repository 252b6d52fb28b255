// One entry of the model table (aprmpc.control.model_table.ModelTable._compute without the
// tube's input terms and the controller's checks): RNEA, the regressor columns of the
// adapted bodies, the ABA derivatives and their ZOH at the middle of the sample, the affine
// term, the ancillary gain, the terminal law's correction and the certificate quantities.
// Used by the hot path's step (Hotpath::compute_row) and, before it exists, by the Python
// ModelTable of a controller whose backend is not "python" (the certification at reset).
#pragma once
#include "common.hpp"
#include "dynamics.hpp"
#include "kernels.hpp"

namespace hp {

// where one row goes (row-major blocks of the table arrays)
struct RowOut {
  double *u, *tau_rest, *Y, *A, *B, *D, *K, *v_term, *D_res, *delta_A, *delta_B, *a_eff, *Minv;
};

struct RowSpec {
  int n = 0;
  double Ts = 0.0;
  RowMat Av_target, A_bar;  // (n x 2n), (2n x 2n): the ancillary loop's target
  Kron2 V, Vinv;
  Vec a_bar;                // (n) the declared W [rad/s^2]
  std::vector<int> table_cols, table_joints;
};

class RowKernel {
 public:
  RowKernel(Dynamics* dyn, RowSpec spec);  // dyn borrowed
  int pc() const { return pc_; }
  // xr: rows r and r + 1 of the reference (2 x 2n); acc: rows r and r + 1 (2 x n)
  void compute(const double* xr, const double* acc, const RowOut& out);

 private:
  Dynamics* dyn_;
  RowSpec s_;
  int n_, nx_, pc_;
  Zoh zoh_;
  RowMat Aq_, Av_, Minv_, Yfull_, nxnx_, nxnx2_, nn_, nxn_, lu_;
  Vec params_, c_, d_, xm_, am_;
  std::vector<int> piv_;
};

}  // namespace hp
