#include "kernels.hpp"

#include <cstring>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(HOTPATH_NO_CLONES)
#define HP_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define HP_CLONES
#endif

namespace hp {

namespace {

// 4 doubles in one AVX register (two SSE2 registers in the baseline clone)
typedef double v4 __attribute__((vector_size(32)));
__attribute__((always_inline)) inline v4 ld4(const double* p) {
  v4 r;
  std::memcpy(&r, p, sizeof r);
  return r;
}
__attribute__((always_inline)) inline void st4(double* p, v4 v) { std::memcpy(p, &v, sizeof v); }

// one R x W tile of C (R <= 4, W in {8, 4, 1}) in registers: C (+)= op(A) B on it
template <int R, int W, class AOf>
__attribute__((always_inline)) inline void tile(int i, int j, int K, AOf a,
                                                const double* __restrict B, long ldb,
                                                double* __restrict C, long ldc, bool accumulate) {
  constexpr int V = W >= 4 ? W / 4 : 1;  // vectors per row
  if constexpr (W >= 4) {
    v4 x[R][V];
    for (int r = 0; r < R; ++r)
      for (int v = 0; v < V; ++v)
        x[r][v] = accumulate ? ld4(C + (i + r) * ldc + j + 4 * v) : v4{0, 0, 0, 0};
    for (int k = 0; k < K; ++k) {
      const double* b = B + k * ldb + j;
      v4 bv[V];
      for (int v = 0; v < V; ++v) bv[v] = ld4(b + 4 * v);
      for (int r = 0; r < R; ++r) {
        const double s = a(i + r, k);
        for (int v = 0; v < V; ++v) x[r][v] += s * bv[v];
      }
    }
    for (int r = 0; r < R; ++r)
      for (int v = 0; v < V; ++v) st4(C + (i + r) * ldc + j + 4 * v, x[r][v]);
  } else {
    double x[R];
    for (int r = 0; r < R; ++r) x[r] = accumulate ? C[(i + r) * ldc + j] : 0.0;
    for (int k = 0; k < K; ++k) {
      const double b = B[k * ldb + j];
      for (int r = 0; r < R; ++r) x[r] += a(i + r, k) * b;
    }
    for (int r = 0; r < R; ++r) C[(i + r) * ldc + j] = x[r];
  }
}

template <int R, class AOf>
__attribute__((always_inline)) inline void row_tiles(int i, int K, int N, AOf a,
                                                     const double* __restrict B, long ldb,
                                                     double* __restrict C, long ldc,
                                                     bool accumulate) {
  int j = 0;
  for (; j + 8 <= N; j += 8) tile<R, 8>(i, j, K, a, B, ldb, C, ldc, accumulate);
  for (; j + 4 <= N; j += 4) tile<R, 4>(i, j, K, a, B, ldb, C, ldc, accumulate);
  for (; j < N; ++j) tile<R, 1>(i, j, K, a, B, ldb, C, ldc, accumulate);
}

// C (M x N) (+)= op(A) B, op(A)(i, k) = a(i, k): rows of C by 4 / 2 / 1, columns by 8 / 4 / 1
template <class AOf>
__attribute__((always_inline)) inline void gemm_tiles(int M, int K, int N, AOf a,
                                                      const double* __restrict B, long ldb,
                                                      double* __restrict C, long ldc,
                                                      bool accumulate) {
  int i = 0;
  for (; i + 4 <= M; i += 4) row_tiles<4>(i, K, N, a, B, ldb, C, ldc, accumulate);
  if (i + 2 <= M) {
    row_tiles<2>(i, K, N, a, B, ldb, C, ldc, accumulate);
    i += 2;
  }
  if (i < M) row_tiles<1>(i, K, N, a, B, ldb, C, ldc, accumulate);
}

}  // namespace

HP_CLONES void gemm_nn(int M, int K, int N, const double* __restrict A, long lda,
                       const double* __restrict B, long ldb, double* __restrict C, long ldc,
                       bool accumulate) {
  gemm_tiles(M, K, N, [A, lda](int i, int k) { return A[i * lda + k]; }, B, ldb, C, ldc,
             accumulate);
}

HP_CLONES void gemm_tn(int M, int K, int N, const double* __restrict A, long lda,
                       const double* __restrict B, long ldb, double* __restrict C, long ldc,
                       bool accumulate) {
  gemm_tiles(M, K, N, [A, lda](int i, int k) { return A[k * lda + i]; }, B, ldb, C, ldc,
             accumulate);
}

HP_CLONES void tube_input_sums(int L, int n, const double* alpha, const double* beta,
                               const double* K, long ldk, const double* a_bar, int Np,
                               double* out) {
  // out (Np + 1 rows used of (Np + 2) x n): row i + 1 = sum_{l <= i} |alpha_l K_q + beta_l K_v| a
  // for i < min(Np, L), later rows the full sum (TubeTerms.input_terms without its tail).
  // The first min(Np, L) terms one by one (their partial sums are rows), the rest (L ~ 100)
  // summed four terms per vector.
  const int m = Np < L ? Np : L;
  for (int u = 0; u < n; ++u) {
    const double* kq = K + u * ldk;
    const double* kv = kq + n;
    double csum = 0.0;
    for (int l = 0; l < m; ++l) {
      double t = 0.0;
      for (int w = 0; w < n; ++w) t += std::abs(kq[w] * alpha[l] + kv[w] * beta[l]) * a_bar[w];
      csum += t;
      out[(l + 1) * n + u] = csum;
    }
    v4 acc = {0.0, 0.0, 0.0, 0.0};
    const int l4 = m + ((L - m) / 4) * 4;
    double rest = 0.0;
    for (int w = 0; w < n; ++w) {
      const double cq = kq[w], cv = kv[w], aw = a_bar[w];
      for (int l = m; l < l4; l += 4) {
        const v4 x = ld4(alpha + l) * cq + ld4(beta + l) * cv;
        acc += (x < 0.0 ? -x : x) * aw;
      }
      for (int l = l4; l < L; ++l) rest += std::abs(cq * alpha[l] + cv * beta[l]) * aw;
    }
    csum += ((acc[0] + acc[1]) + (acc[2] + acc[3])) + rest;
    for (int j = m + 1; j < Np + 2; ++j) out[j * n + u] = csum;
  }
}

HP_CLONES void gemv_n(int M, int K, const double* __restrict A, long lda,
                      const double* __restrict x, double* __restrict y, bool accumulate) {
  for (int i = 0; i < M; ++i) {
    const double* a = A + i * lda;
    double s = accumulate ? y[i] : 0.0;
    for (int k = 0; k < K; ++k) s += a[k] * x[k];
    y[i] = s;
  }
}

HP_CLONES void gemv_t(int M, int K, const double* __restrict A, long lda,
                      const double* __restrict x, double* __restrict y, bool accumulate) {
  if (!accumulate)
    for (int i = 0; i < M; ++i) y[i] = 0.0;
  for (int k = 0; k < K; ++k) {
    const double xk = x[k];
    const double* __restrict a = A + k * lda;
    for (int i = 0; i < M; ++i) y[i] += a[i] * xk;
  }
}

namespace {
// 1 / (4 i + k + 1)!  (discretize._PHI1)
double phi1_coef(int i, int k) {
  double f = 1.0;
  for (int j = 2; j <= 4 * i + k + 1; ++j) f *= j;
  return 1.0 / f;
}
}  // namespace

Zoh::Zoh(int n, double Ts) : n_(n), nx_(2 * n), Ts_(Ts) {
  const int nx = nx_;
  for (int i = 0; i < 4; ++i)
    for (int k = 0; k < 4; ++k) coef_[i][k] = phi1_coef(i, k);
  Aqh_.resize(n, n);
  Avh_.resize(n, n);
  for (RowMat* m : {&S1_, &S2_, &S3_, &Y4_, &phi_, &tmp_, &A_, &A2_}) m->resize(nx, nx);
  for (auto& p : P_) p.resize(nx, nx);
  rest_.resize(nx, n + 1);
  rest2_.resize(nx, n + 1);
}

void Zoh::left_Al(const RowMat& Aqh, const RowMat& Avh, double h, const RowMat& N,
                  RowMat& out) {
  const int n = n_, nx = nx_;
  const double* Np_ = N.data();
  double* o = out.data();
  for (long i = 0; i < static_cast<long>(n) * nx; ++i) o[i] = h * Np_[n * nx + i];
  gemm_nn(n, n, nx, Aqh.data(), n, Np_, nx, o + n * nx, nx);
  gemm_nn(n, n, nx, Avh.data(), n, Np_ + n * nx, nx, o + n * nx, nx, true);
}

void Zoh::operator()(const RowMat& Aq, const RowMat& Av, const RowMat& Minv, const Vec& c,
                     double* A_out, double* B_out, double* d_out) {
  const int n = n_, nx = nx_;
  double h = Ts_;
  // ||A_l h||_1 <= sqrt(nx) ||A_l h||_F, as discretize.py
  const double fro2 = static_cast<double>(n) + Aq.squaredNorm() + Av.squaredNorm();
  const double norm = std::sqrt(nx * fro2) * h;
  int s = 0;
  if (norm > 1.0) {
    s = static_cast<int>(std::ceil(std::log2(norm)));
    h = h / std::ldexp(1.0, s);
  }
  Aqh_ = Aq * h;
  Avh_ = Av * h;
  // S1 = A_l h, S2 = S1^2, S3 = S1^3, Y4 = S1^4
  S1_.setZero();
  for (int i = 0; i < n; ++i) S1_(i, n + i) = h;
  S1_.bottomLeftCorner(n, n) = Aqh_;
  S1_.bottomRightCorner(n, n) = Avh_;
  left_Al(Aqh_, Avh_, h, S1_, S2_);
  left_Al(Aqh_, Avh_, h, S2_, S3_);
  left_Al(Aqh_, Avh_, h, S3_, Y4_);
  // P_i = sum_k PHI1[i, k] S_k (S_0 = I)
  for (int i = 0; i < 4; ++i) {
    const double c1 = coef_[i][1], c2 = coef_[i][2], c3 = coef_[i][3];
    double* p = P_[i].data();
    const double *s1 = S1_.data(), *s2 = S2_.data(), *s3 = S3_.data();
    for (long k = 0; k < static_cast<long>(nx) * nx; ++k) p[k] = c1 * s1[k] + c2 * s2[k] + c3 * s3[k];
    for (int k = 0; k < nx; ++k) p[k * nx + k] += coef_[i][0];
  }
  // phi = P0 + Y4 (P1 + Y4 (P2 + Y4 P3))
  const double* Y4 = Y4_.data();
  phi_ = P_[2];
  gemm_nn(nx, nx, nx, Y4, nx, P_[3].data(), nx, phi_.data(), nx, true);
  tmp_ = P_[1];
  gemm_nn(nx, nx, nx, Y4, nx, phi_.data(), nx, tmp_.data(), nx, true);
  phi_ = P_[0];
  gemm_nn(nx, nx, nx, Y4, nx, tmp_.data(), nx, phi_.data(), nx, true);
  // top = h phi [A_l | B_l | c] + [I 0 0], phi = [F1 F2] (column blocks)
  const double* ph = phi_.data();
  double* A = A_.data();
  gemm_nn(nx, n, n, ph + n, nx, Aq.data(), n, A, nx);  // F2 Aq
  for (int r = 0; r < nx; ++r)
    for (int k = 0; k < n; ++k) A[r * nx + n + k] = ph[r * nx + k];  // F1
  gemm_nn(nx, n, n, ph + n, nx, Av.data(), n, A + n, nx, true);  // + F2 Av
  for (long k = 0; k < static_cast<long>(nx) * nx; ++k) A[k] *= h;
  for (int k = 0; k < nx; ++k) A[k * nx + k] += 1.0;
  double* R = rest_.data();
  gemm_nn(nx, n, n, ph + n, nx, Minv.data(), n, R, n + 1);  // F2 Minv
  for (int r = 0; r < nx; ++r) {
    double acc = 0.0;
    for (int k = 0; k < nx; ++k) acc += ph[r * nx + k] * c[k];
    R[r * (n + 1) + n] = acc;
  }
  for (long k = 0; k < static_cast<long>(nx) * (n + 1); ++k) R[k] *= h;
  // doubling: A(2h) = A(h)^2, [B d](2h) = A(h) [B d](h) + [B d](h)
  for (int i = 0; i < s; ++i) {
    rest2_ = rest_;
    gemm_nn(nx, nx, n + 1, A_.data(), nx, rest_.data(), n + 1, rest2_.data(), n + 1, true);
    gemm_nn(nx, nx, nx, A_.data(), nx, A_.data(), nx, A2_.data(), nx);
    A_.swap(A2_);
    rest_.swap(rest2_);
  }
  MapM(A_out, nx, nx) = A_;
  MapM(B_out, nx, n) = rest_.leftCols(n);
  MapV(d_out, nx) = rest_.col(n);
}

}  // namespace hp
