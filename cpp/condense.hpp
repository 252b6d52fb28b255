// The condensed QP of aprmpc.control.condensed_qp.CondensedQP.condense, by stage recursion.
//
// e_{j+1} = A_j e_j + B_j du_j + D_j stacked as E = G dU + E_free, G block lower triangular
// with G_{ik} = A_i ... A_{k+1} B_k: the block rows by G_i = A_i G_{i-1} (new column B_i), the
// free response E_i = A_i E_{i-1} + D_i. The Hessian H = G' Q G + R by block recursion,
// backwards over the stages: W_j = Q_j G_j + A_{j+1}' W_{j+1} (only its columns k <= j are
// needed) and H_{jk} = B_j' W_j[:, k] for k <= j (= B_j' P_j G_{jk} with the cost-to-go
// P_j = Q_j + A_{j+1}' P_{j+1} A_{j+1}, in products wide enough to vectorise); the gradient
// g_j = B_j' l_j with l_j = Q_j E_j + A_{j+1}' l_{j+1}. O(Np) for E_free and g, O(Np^2) for
// the blocks of G and H (their size). No dense transition matrix.
#pragma once
#include "common.hpp"

namespace hp {

struct CondenseSpec {
  int n = 0, nx = 0, Np = 0, nr = 0;  // nu = n
  bool braking = false;               // row_map = [I; [diag(c) I]] (nr = nx + n)
  Vec brake_c;                        // (n)
  std::vector<RowMat> Qs;             // Np blocks (nx x nx), objective-scaled, last = H
  RowMat Rs;                          // (n x n), objective-scaled
  Kron2 Vinv;                         // the terminal rows V^-1 (when terminal)
  bool terminal = false;
};

class Condenser {
 public:
  explicit Condenser(const CondenseSpec& spec);
  CondenseSpec s;
  // A, B, D: the Np consecutive table rows (row-major blocks), e0 (nx)
  void condense(const double* A, const double* B, const double* D, const double* e0);
  // the two halves of condense: what needs only the rows (G, C, H: O(Np^2), computable
  // before the measurement) and what needs e0 (E_free, E_rows, g: O(Np))
  void matrices(const double* A, const double* B);
  void vectors(const double* A, const double* B, const double* D, const double* e0);
  // vectors = free_response (E_free, E_rows: the bounds need them) + gradient (g, from
  // E_free: only ProxQP needs it)
  void free_response(const double* A, const double* D, const double* e0);
  void gradient(const double* A, const double* B);
  // C = [C_rows; C_term]: (Np nr + nx) x (Np n); stage i's rows i nr .. i nr + nx - 1 are G_i
  RowMat C;
  RowMat H;     // (Np n) x (Np n)
  Vec g;        // (Np n)
  RowMat E;     // E_free (Np x nx)
  RowMat Erows; // row_map E_free per stage (Np x nr)
  // Z = G x per stage by the recursion z_i = A_i z_{i-1} + B_i x_i, shape (Np x nx)
  void response(const double* A, const double* B, const double* x, RowMat& Z) const;
  // The unconstrained minimiser -H^-1 g without H (CondensedQP._riccati): the Riccati
  // recursion of the same LQ problem, backwards over the stages (gains: needs only the
  // rows, D included; false when a stage's R + B'SB is not positive definite) and forwards
  // from e0 (rollout: x (Np n) and the predicted errors E = G x + E_free, Np x nx). O(Np).
  bool gains(const double* A, const double* B, const double* D);
  void rollout(const double* A, const double* B, const double* D, const double* e0, double* x,
               RowMat& Epred) const;

 private:
  RowMat lam_, Wa_, Wb_;
  // Riccati: the gains du_j = K_j e_j + k_j, and the work of the backward pass
  std::vector<RowMat> K_;
  RowMat kff_, P_, S_, SB_, M_, Acl_, SAcl_, RK_, Pt_;
  Vec p_, sv_, kv_, c_, tmp_, Rk_;
  std::vector<bool> qdiag_;
  std::vector<Vec> qd_;
};

}  // namespace hp
