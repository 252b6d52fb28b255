// Small dense kernels of a model-table row (Eigen only).
#pragma once
#include "common.hpp"

namespace hp {

// Zero-order hold of the linearisation x' = A_l x + B_l u + c with
// A_l = [[0, I], [A_q, A_v]], B_l = [0; M^-1]: the algorithm of
// aprmpc.model.discretize.ZOHDiscretizer (A = I + phi1(Y) Y, [B d] = Ts phi1(Y) [B_l c],
// Y = A_l Ts, degree-15 Paterson-Stockmeyer series of phi1 after scaling ||Y|| <= 1, undone
// by doubling), with the products by A_l done blockwise (half the work of dense ones).
class Zoh {
 public:
  Zoh(int n, double Ts);
  // Aq, Av, Minv: (n x n); c: (2n). Writes A (2n x 2n), B (2n x n), d (2n), row-major.
  void operator()(const RowMat& Aq, const RowMat& Av, const RowMat& Minv, const Vec& c,
                  double* A, double* B, double* d);

 private:
  int n_, nx_;
  double Ts_;
  RowMat S1_, S2_, S3_, Y4_, P_[4], phi_, tmp_, A_, rest_, A2_, rest2_, Aqh_, Avh_;
  double coef_[4][4];
  // out = (h A_l) N for N (2n x m)
  void left_Al(const RowMat& Aqh, const RowMat& Avh, double h, const RowMat& N, RowMat& out);
};

}  // namespace hp
