#include "condense.hpp"

namespace hp {

Condenser::Condenser(const CondenseSpec& spec) : s(spec) {
  const int n = s.n, nx = s.nx, Np = s.Np, nr = s.nr, N = Np * n;
  C = RowMat::Zero(Np * nr + nx, N);  // the zeros above G's block diagonal are never written
  H = RowMat::Zero(N, N);
  g = Vec::Zero(N);
  E = RowMat::Zero(Np, nx);
  Erows = RowMat::Zero(Np, nr);
  lam_ = RowMat::Zero(Np, nx);
  Wa_ = RowMat::Zero(nx, N);
  Wb_ = RowMat::Zero(nx, N);
  for (int j = 0; j < Np; ++j) {  // the stage weights of Q are diagonal (not the terminal one)
    const RowMat& Q = s.Qs[j];
    const bool diag = (Q - RowMat(Q.diagonal().asDiagonal())).cwiseAbs().maxCoeff() == 0.0;
    qdiag_.push_back(diag);
    qd_.push_back(Q.diagonal());
  }
  K_.assign(Np, RowMat::Zero(n, nx));
  kff_ = RowMat::Zero(Np, n);
  P_ = S_ = Acl_ = SAcl_ = Pt_ = RowMat::Zero(nx, nx);
  SB_ = RowMat::Zero(nx, n);
  M_ = RowMat::Zero(n, n);
  RK_ = RowMat::Zero(n, nx);
  p_ = sv_ = c_ = tmp_ = Vec::Zero(nx);
  kv_ = Rk_ = Vec::Zero(n);
}

bool Condenser::gains(const double* Ap, const double* Bp, const double* Dp) {
  // V_j(e) = min_du 1/2 e'^T Q_j e' + 1/2 du^T R du + V_{j+1}(e'), e' = A_j e + B_j du + D_j,
  // V_{j+1}(e) = 1/2 e^T P e + p^T e, V_Np = 0: with S = Q_j + P, s = p,
  // K_j = -(R + B'SB)^-1 B'S A, k_j = -(R + B'SB)^-1 (B'S D + B's), and with
  // A_cl = A + B K_j, c = B k_j + D: P <- A_cl' S A_cl + K_j' R K_j, p <- A_cl' (S c + s) + K_j' R k_j
  const int n = s.n, nx = s.nx, Np = s.Np;
  const long sA = static_cast<long>(nx) * nx, sB = static_cast<long>(nx) * n;
  const double* R = s.Rs.data();
  double *S = S_.data(), *P = P_.data(), *SB = SB_.data(), *M = M_.data(), *Acl = Acl_.data();
  double *SAcl = SAcl_.data(), *Pt = Pt_.data(), *RK = RK_.data();
  double *p = p_.data(), *sv = sv_.data(), *kv = kv_.data(), *c = c_.data(), *tmp = tmp_.data();
  double* Rk = Rk_.data();
  for (int j = Np - 1; j >= 0; --j) {
    const double* A = Ap + j * sA;
    const double* B = Bp + j * sB;
    const double* D = Dp + static_cast<long>(j) * nx;
    const double* Q = s.Qs[j].data();
    const bool last = j == Np - 1;
    for (long i = 0; i < sA; ++i) S[i] = last ? Q[i] : Q[i] + P[i];
    for (int i = 0; i < nx; ++i) sv[i] = last ? 0.0 : p[i];
    gemm_nn(nx, nx, n, S, nx, B, n, SB, n);   // S B
    gemm_tn(n, nx, n, B, n, SB, n, M, n);     // B' S B
    for (int i = 0; i < n * n; ++i) M[i] += R[i];
    if (!chol_factor(n, M)) return false;
    double* K = K_[j].data();
    double* k = kff_.data() + static_cast<long>(j) * n;
    gemm_tn(n, nx, nx, SB, n, A, nx, K, nx);  // B' S A
    chol_solve(n, M, K, nx, nx);
    for (long i = 0; i < static_cast<long>(n) * nx; ++i) K[i] = -K[i];
    gemv_t(n, nx, SB, n, D, kv);              // B' S D + B' s
    gemv_t(n, nx, B, n, sv, kv, true);
    chol_solve(n, M, kv, 1, 1);
    for (int i = 0; i < n; ++i) k[i] = -kv[i];
    for (long i = 0; i < sA; ++i) Acl[i] = A[i];
    gemm_nn(nx, n, nx, B, n, K, nx, Acl, nx, true);  // A + B K
    gemv_n(nx, n, B, n, k, c);                       // B k + D
    for (int i = 0; i < nx; ++i) c[i] += D[i];
    gemm_nn(nx, nx, nx, S, nx, Acl, nx, SAcl, nx);
    gemm_tn(nx, nx, nx, Acl, nx, SAcl, nx, Pt, nx);  // A_cl' S A_cl
    gemm_nn(n, n, nx, R, n, K, nx, RK, nx);
    gemm_tn(nx, n, nx, K, nx, RK, nx, Pt, nx, true);  // + K' R K
    for (int a = 0; a < nx; ++a)
      for (int b = 0; b < nx; ++b) P[a * nx + b] = 0.5 * (Pt[a * nx + b] + Pt[b * nx + a]);
    gemv_n(nx, nx, S, nx, c, tmp);  // S c + s
    for (int i = 0; i < nx; ++i) tmp[i] += sv[i];
    gemv_t(nx, nx, Acl, nx, tmp, p);  // A_cl' (S c + s)
    gemv_n(n, n, R, n, k, Rk);
    gemv_t(nx, n, K, nx, Rk, p, true);  // + K' R k
  }
  return true;
}

void Condenser::rollout(const double* Ap, const double* Bp, const double* Dp, const double* e0,
                        double* x, RowMat& Epred) const {
  const int n = s.n, nx = s.nx, Np = s.Np;
  const long sA = static_cast<long>(nx) * nx, sB = static_cast<long>(nx) * n;
  if (Epred.rows() != Np || Epred.cols() != nx) Epred.resize(Np, nx);
  double* ep = Epred.data();
  const double* e = e0;
  for (int j = 0; j < Np; ++j) {
    double* du = x + static_cast<long>(j) * n;
    gemv_n(n, nx, K_[j].data(), nx, e, du);
    for (int i = 0; i < n; ++i) du[i] += kff_(j, i);
    double* en = ep + static_cast<long>(j) * nx;
    gemv_n(nx, nx, Ap + j * sA, nx, e, en);
    gemv_n(nx, n, Bp + j * sB, n, du, en, true);
    for (int i = 0; i < nx; ++i) en[i] += Dp[static_cast<long>(j) * nx + i];
    e = en;
  }
}

void Condenser::condense(const double* Ap, const double* Bp, const double* Dp, const double* e0) {
  matrices(Ap, Bp);
  vectors(Ap, Bp, Dp, e0);
}

void Condenser::matrices(const double* Ap, const double* Bp) {
  const int n = s.n, nx = s.nx, Np = s.Np, nr = s.nr;
  const long N = static_cast<long>(Np) * n, ldc = N;
  const long sA = static_cast<long>(nx) * nx, sB = static_cast<long>(nx) * n;
  double* Cp = C.data();
  auto Gi = [&](int i) { return Cp + static_cast<long>(i) * nr * ldc; };  // stage i's rows
  auto put_B = [&](int i) {  // G_{ii} = B_i
    const double* b = Bp + i * sB;
    double* g = Gi(i) + static_cast<long>(i) * n;
    for (int r = 0; r < nx; ++r)
      for (int c = 0; c < n; ++c) g[r * ldc + c] = b[r * n + c];
  };
  // G, forward: G_i = A_i G_{i-1} (+ column B_i)
  put_B(0);
  for (int i = 1; i < Np; ++i) {
    gemm_nn(nx, nx, i * n, Ap + i * sA, nx, Gi(i - 1), ldc, Gi(i), ldc);
    put_B(i);
  }
  // braking rows v + c q of every stage (only the nonzero columns)
  if (s.braking) {
    for (int i = 0; i < Np; ++i) {
      const int cols = (i + 1) * n;
      double* g = Gi(i);
      for (int r = 0; r < n; ++r) {
        const double c = s.brake_c[r];
        const double* gq = g + r * ldc;
        const double* gv = g + (n + r) * ldc;
        double* gb = g + (nx + r) * ldc;
        for (int j = 0; j < cols; ++j) gb[j] = c * gq[j] + gv[j];
      }
    }
  }
  // terminal rows C_f = V^-1 G_{Np-1}
  if (s.terminal) {
    const auto& V = s.Vinv;
    const double* g = Gi(Np - 1);
    double* t = Cp + static_cast<long>(Np) * nr * ldc;
    for (int r = 0; r < n; ++r) {
      const double* gq = g + r * ldc;
      const double* gv = g + (n + r) * ldc;
      double* t0 = t + r * ldc;
      double* t1 = t + (n + r) * ldc;
      for (long j = 0; j < N; ++j) {
        t0[j] = V.a00 * gq[j] + V.a01 * gv[j];
        t1[j] = V.a10 * gq[j] + V.a11 * gv[j];
      }
    }
  }
  // backward: W_j = Q_j G_j + A_{j+1}' W_{j+1} (the columns k <= j suffice), then
  // H_{jk} = B_j' W_j[:, k] (k <= j)
  double* Hp = H.data();
  double* W = Wa_.data();
  double* Wn = Wb_.data();
  for (int j = Np - 1; j >= 0; --j) {
    const int cols = (j + 1) * n;
    const double* Gj = Gi(j);
    if (j == Np - 1) {  // W_{Np-1} = Q_{Np-1} G_{Np-1}
      for (int r = 0; r < nx; ++r)
        for (int c = 0; c < cols; ++c) Wn[r * N + c] = 0.0;
    } else {  // A_{j+1}' W_{j+1}
      gemm_tn(nx, nx, cols, Ap + (j + 1) * sA, nx, W, N, Wn, N);
    }
    if (qdiag_[j]) {
      const double* q = qd_[j].data();
      for (int r = 0; r < nx; ++r) {
        const double qr = q[r];
        const double* g = Gj + r * ldc;
        double* w = Wn + r * N;
        for (int c = 0; c < cols; ++c) w[c] += qr * g[c];
      }
    } else {
      gemm_nn(nx, nx, cols, s.Qs[j].data(), nx, Gj, ldc, Wn, N, true);
    }
    gemm_tn(n, nx, cols, Bp + j * sB, n, Wn, N, Hp + static_cast<long>(j) * n * N, N);
    for (int r = 0; r < n; ++r)
      for (int c = 0; c < n; ++c) Hp[(j * n + r) * N + j * n + c] += s.Rs(r, c);
    std::swap(W, Wn);
  }
  // the diagonal blocks symmetrised, the upper triangle by symmetry
  for (long a = 0; a < N; ++a) {
    const long ja = a / n;
    for (long b = a + 1; b < (ja + 1) * n; ++b) {
      const double v = 0.5 * (Hp[a * N + b] + Hp[b * N + a]);
      Hp[a * N + b] = Hp[b * N + a] = v;
    }
    for (long b = (ja + 1) * n; b < N; ++b) Hp[a * N + b] = Hp[b * N + a];
  }
}

void Condenser::vectors(const double* Ap, const double* Bp, const double* Dp, const double* e0) {
  free_response(Ap, Dp, e0);
  gradient(Ap, Bp);
}

void Condenser::free_response(const double* Ap, const double* Dp, const double* e0) {
  const int n = s.n, nx = s.nx, Np = s.Np, nr = s.nr;
  const long sA = static_cast<long>(nx) * nx;
  double* Ep = E.data();
  // E_free, forward: E_i = A_i E_{i-1} + D_i
  gemv_n(nx, nx, Ap, nx, e0, Ep);
  for (int r = 0; r < nx; ++r) Ep[r] += Dp[r];
  for (int i = 1; i < Np; ++i) {
    double* e = Ep + static_cast<long>(i) * nx;
    gemv_n(nx, nx, Ap + i * sA, nx, e - nx, e);
    for (int r = 0; r < nx; ++r) e[r] += Dp[i * nx + r];
  }
  // row_map E_free per stage (the braking rows v + c q)
  double* Er = Erows.data();
  for (int i = 0; i < Np; ++i) {
    const double* e = Ep + static_cast<long>(i) * nx;
    double* er = Er + static_cast<long>(i) * nr;
    for (int r = 0; r < nx; ++r) er[r] = e[r];
    if (!s.braking) continue;
    for (int r = 0; r < n; ++r) er[nx + r] = s.brake_c[r] * e[r] + e[n + r];
  }
}

void Condenser::gradient(const double* Ap, const double* Bp) {
  const int n = s.n, nx = s.nx, Np = s.Np;
  const long sA = static_cast<long>(nx) * nx, sB = static_cast<long>(nx) * n;
  const double* Ep = E.data();
  // backward: l_j = Q_j E_j + A_{j+1}' l_{j+1}, g_j = B_j' l_j
  double* lam = lam_.data();
  for (int j = Np - 1; j >= 0; --j) {
    double* l = lam + static_cast<long>(j) * nx;
    const double* e = Ep + static_cast<long>(j) * nx;
    if (j == Np - 1) {
      for (int r = 0; r < nx; ++r) l[r] = 0.0;
    } else {
      gemv_t(nx, nx, Ap + (j + 1) * sA, nx, l + nx, l);
    }
    if (qdiag_[j]) {
      const double* q = qd_[j].data();
      for (int r = 0; r < nx; ++r) l[r] += q[r] * e[r];
    } else {
      gemv_n(nx, nx, s.Qs[j].data(), nx, e, l, true);
    }
    gemv_t(n, nx, Bp + j * sB, n, l, g.data() + j * n);
  }
}

void Condenser::response(const double* Ap, const double* Bp, const double* x, RowMat& Z) const {
  const int n = s.n, nx = s.nx, Np = s.Np;
  if (Z.rows() != Np || Z.cols() != nx) Z.resize(Np, nx);
  double* z = Z.data();
  gemv_n(nx, n, Bp, n, x, z);
  for (int i = 1; i < Np; ++i) {
    double* zi = z + static_cast<long>(i) * nx;
    gemv_n(nx, nx, Ap + static_cast<long>(i) * nx * nx, nx, zi - nx, zi);
    gemv_n(nx, n, Bp + static_cast<long>(i) * nx * n, n, x + i * n, zi, true);
  }
}

}  // namespace hp
