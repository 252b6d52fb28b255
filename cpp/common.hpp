// Shared types of the hot path. Eigen only: no Pinocchio, ProxQP or Python here.
#pragma once
#include <Eigen/Dense>
#include <cmath>
#include <vector>

namespace hp {

using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Vec = Eigen::VectorXd;
using MapM = Eigen::Map<RowMat>;
using CMapM = Eigen::Map<const RowMat>;
using MapV = Eigen::Map<Vec>;
using CMapV = Eigen::Map<const Vec>;

constexpr double INF = 1e20;  // ProxQP's "no bound" (aprmpc.control.condensed_qp.INF)

// The 2x2 per-joint matrix of InertiaShapedGain (V = kron(V2, I_n)) applied to block
// rows / columns of (2n x m) and (m x 2n) matrices.
struct Kron2 {
  double a00 = 0, a01 = 0, a10 = 0, a11 = 0;
  // out = kron(M2, I_n) * X   (X: 2n x m)
  template <class In, class Out>
  void left(int n, const In& X, Out& out) const {
    out.topRows(n) = a00 * X.topRows(n) + a01 * X.bottomRows(n);
    out.bottomRows(n) = a10 * X.topRows(n) + a11 * X.bottomRows(n);
  }
  // out = X * kron(M2, I_n)   (X: m x 2n)
  template <class In, class Out>
  void right(int n, const In& X, Out& out) const {
    out.leftCols(n) = a00 * X.leftCols(n) + a10 * X.rightCols(n);
    out.rightCols(n) = a01 * X.leftCols(n) + a11 * X.rightCols(n);
  }
};

}  // namespace hp

namespace hp {

// Small dense products on row-major storage by rows (axpy over contiguous rows), the form
// that suits these sizes (inner dimensions <= 2 nv, outer up to Np nv): no packing, no
// temporaries. Defined in kernels.cpp, compiled for x86-64-v3 (AVX2, FMA) and the baseline,
// chosen by the CPU at load time (GCC/Clang function multiversioning): raw pointers only, so
// no Eigen object crosses the two instruction sets.
// C (M x N) = A (M x K) * B (K x N), or += with accumulate
void gemm_nn(int M, int K, int N, const double* A, long lda, const double* B, long ldb,
             double* C, long ldc, bool accumulate = false);
// C (M x N) = A' * B with A (K x M), B (K x N) row-major (or += with accumulate)
void gemm_tn(int M, int K, int N, const double* A, long lda, const double* B, long ldb,
             double* C, long ldc, bool accumulate = false);
// TubeTerms.input_terms(K, Np) without the tail (added by the caller to row Np + 1); n <= 64
void tube_input_sums(int L, int n, const double* alpha, const double* beta, const double* K,
                     long ldk, const double* a_bar, int Np, double* out);
// y (M) = A (M x K) x  (or += with accumulate)
void gemv_n(int M, int K, const double* A, long lda, const double* x, double* y,
            bool accumulate = false);
// y (M) = A' x with A (K x M)   (or += with accumulate)
void gemv_t(int M, int K, const double* A, long lda, const double* x, double* y,
            bool accumulate = false);

}  // namespace hp

namespace hp {

// LU with partial pivoting of a small n x n row-major matrix, in place (LAPACK getf2's
// algorithm: the pivot is the largest |a| of the column). False when singular.
inline bool lu_factor(int n, double* a, int* piv) {
  bool ok = true;
  for (int k = 0; k < n; ++k) {
    int p = k;
    double best = std::abs(a[k * n + k]);
    for (int i = k + 1; i < n; ++i)
      if (std::abs(a[i * n + k]) > best) {
        best = std::abs(a[i * n + k]);
        p = i;
      }
    piv[k] = p;
    if (p != k)
      for (int j = 0; j < n; ++j) std::swap(a[k * n + j], a[p * n + j]);
    const double d = a[k * n + k];
    if (d == 0.0) {
      ok = false;
      continue;
    }
    const double inv = 1.0 / d;
    for (int i = k + 1; i < n; ++i) {
      const double l = a[i * n + k] *= inv;
      for (int j = k + 1; j < n; ++j) a[i * n + j] -= l * a[k * n + j];
    }
  }
  return ok;
}

// solve (LU) X = B in place; B is n x m row-major with row stride ldb
inline void lu_solve(int n, const double* lu, const int* piv, double* b, int m, long ldb) {
  for (int k = 0; k < n; ++k)
    if (piv[k] != k)
      for (int j = 0; j < m; ++j) std::swap(b[k * ldb + j], b[piv[k] * ldb + j]);
  for (int i = 1; i < n; ++i)  // L y = b (unit diagonal)
    for (int k = 0; k < i; ++k) {
      const double l = lu[i * n + k];
      for (int j = 0; j < m; ++j) b[i * ldb + j] -= l * b[k * ldb + j];
    }
  for (int i = n - 1; i >= 0; --i) {  // U x = y
    for (int k = i + 1; k < n; ++k) {
      const double u = lu[i * n + k];
      for (int j = 0; j < m; ++j) b[i * ldb + j] -= u * b[k * ldb + j];
    }
    const double d = lu[i * n + i];
    for (int j = 0; j < m; ++j) b[i * ldb + j] /= d;
  }
}

// Cholesky A = L L' of a small n x n row-major SPD matrix, L in the lower triangle, in
// place. False when a pivot is not positive (or not finite).
inline bool chol_factor(int n, double* a) {
  for (int j = 0; j < n; ++j) {
    double d = a[j * n + j];
    for (int k = 0; k < j; ++k) d -= a[j * n + k] * a[j * n + k];
    if (!(d > 0.0) || !std::isfinite(d)) return false;
    d = std::sqrt(d);
    a[j * n + j] = d;
    for (int i = j + 1; i < n; ++i) {
      double v = a[i * n + j];
      for (int k = 0; k < j; ++k) v -= a[i * n + k] * a[j * n + k];
      a[i * n + j] = v / d;
    }
  }
  return true;
}

// solve (L L') X = B in place; B is n x m row-major with row stride ldb
inline void chol_solve(int n, const double* l, double* b, int m, long ldb) {
  for (int i = 0; i < n; ++i) {  // L y = b
    double* bi = b + i * ldb;
    for (int k = 0; k < i; ++k) {
      const double lik = l[i * n + k];
      const double* bk = b + k * ldb;
      for (int j = 0; j < m; ++j) bi[j] -= lik * bk[j];
    }
    const double d = l[i * n + i];
    for (int j = 0; j < m; ++j) bi[j] /= d;
  }
  for (int i = n - 1; i >= 0; --i) {  // L' x = y
    double* bi = b + i * ldb;
    for (int k = i + 1; k < n; ++k) {
      const double lki = l[k * n + i];
      const double* bk = b + k * ldb;
      for (int j = 0; j < m; ++j) bi[j] -= lki * bk[j];
    }
    const double d = l[i * n + i];
    for (int j = 0; j < m; ++j) bi[j] /= d;
  }
}

}  // namespace hp
