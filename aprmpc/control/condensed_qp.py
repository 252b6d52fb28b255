r"""The nominal MPC problem (paper eqs. 28-33) in condensed form, solved by dense ProxQP.

Error coordinates ``e = x − x_r`` and inputs ``δu = u − u_ff`` with the time-varying affine
model ``e_{j+1} = A_j e_j + B_j δu_j + D_j`` give the stacked prediction
``E = G δU + E_free`` with ``G`` block lower-triangular (block ``(i, j)`` is
``A_i ⋯ A_{j+1} B_j``), formed by the stage recursion ``G_i = A_i G_{i−1}`` (new column
``B_i``) and ``E_{free,i} = A_i E_{free,i−1} + D_i`` — no dense transition matrix. The QP in
``δU ∈ R^{Np nu}`` is

.. math::

    \min_{\delta U} \tfrac12 \delta U^\top (G^\top \bar Q G + \bar R)\,\delta U
        + (G^\top \bar Q E_{free})^\top \delta U
    \quad\text{s.t.}\quad l \le G\,\delta U \le u,\;
    l_f \le C_f\,\delta U \le u_f,\; l_b \le \delta U \le u_b

with ``Q̄ = blkdiag(Q, …, Q, H)``, the tightened state bounds on the rows of ``G``, the
terminal set's rows ``C_f = V^{-1} G_{Np}`` and the input bounds as ProxQP box
constraints. A step first tries the unconstrained minimiser ``−H⁻¹ g`` (by a Riccati
recursion; exact when it is feasible: ``QPSettings.unconstrained_first``); the ProxQP
objects are built once, and every step that calls them updates them in place and
warm-starts from the shifted solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite
from scipy.linalg import cho_solve

_PROXQP = proxsuite.proxqp
SOLVED = _PROXQP.PROXQP_SOLVED
INF = 1e20  #: ProxQP's "no bound"


@dataclass
class QPSettings:
    """ProxQP settings used by the MPC.

    Attributes
    ----------
    eps_abs : float
        Absolute primal/dual residual tolerance (on the objective-scaled problem).
    max_iter : int
        Iteration limit; reaching it counts as a failure (then the relaxed and the soft QP,
        then the fallback).
    max_iter_after_failure : int
        The limit (if lower than ``max_iter``) while one of the last ``failure_memory``
        steps' first QP failed (back to ``max_iter`` after that many steps). A QP the arm's
        state has made infeasible runs to its limit before it is declared failed (the
        infeasibility thresholds are tight, see ``eps_infeasible``): at 500 the steps of a
        lost run took up to 0.4 s and the campaign's lost runs minutes. One limit of 50 for
        every solve gave the same records on the documented scenarios (at most 18
        iterations) and 3.6× less time on the 24 slowest campaign runs, but made the
        SO-100's and SO-101's start-up solves (77–427 iterations, all solved) fall back:
        the lower limit applies only after a failure.
    failure_memory : int
        Steps [samples] the lower limit holds after a step whose first QP failed. With 1
        (the limit back to ``max_iter`` after one solved step) the slowest campaign runs
        (elastic joints: every other hard QP infeasible) alternated a solve at the lower
        limit with a failing one at 500 (135 ms on UR5): such a run took 27 s, 7.8 s with 100.
    max_iter_soft : int
        The soft QP's limit (if lower than ``max_iter``). It runs only after the hard QP
        failed and is always feasible: on the campaign's slowest runs it was solved in 9–12
        outer iterations (at most 50 seen), but on an elastic SO-100 (ad hoc:
        ``tests/_factories.elastic_config(robot, 30.5, 0.4, 0.72)``), whose QPs are badly
        scaled, 90 % of its solves needed up to 310 and the rest more; at a limit of 50
        they all failed, the candidate fallback rang at the resonance and APRMPC lost the
        arm (15 rad), at 500 it tracks to 9.1e-4 rad (MPC without a bias: 6.8e-4).
    max_iter_in : int
        Inner iterations per outer one (ProxQP's default, 1500, let one infeasible step
        run for minutes).
    unconstrained_first : bool
        Before any ProxQP solve, take the unconstrained minimiser ``−H⁻¹ g`` (compiled: by
        the Riccati recursion over the stages, O(Np), :meth:`CondensedQP.riccati`; Python:
        the Cholesky factor of ``H``) when it
        satisfies the input box and the terminal rows exactly and every state row within
        ``row_tol``: a convex QP's unconstrained minimiser that is feasible is its solution
        (exact, where ProxQP stops at ``eps_abs``). The compiled step then forms ``G``,
        ``C`` and ``H`` only on the steps that call ProxQP. On the
        paper's arm the constraints are inactive at nearly every step of the documented
        scenarios, and ProxQP's solve was most of the step.
    screening : bool
        Solve with only the last stage's rows first and keep that solution when it
        satisfies every state row (exact; see :meth:`CondensedQP.solve`).
    row_tol : float
        Violation of a state row [rad or rad/s] still accepted from the screened QP.
    soft_penalty : float
        Weight of the exact-penalty slack of the soft QP (objective-scaled units per
        unit of ``row_scale``), used only when the hard QP fails.
    eps_infeasible : float
        ProxQP's primal/dual infeasibility thresholds. Its default (1e-4) declared
        feasible MPC QPs infeasible (checked against an LP: HiGHS found a feasible point)
        when a velocity limit was active, which sent every such step to the fallback.
    """

    eps_abs: float = 1e-6
    eps_rel: float = 0.0
    max_iter: int = 500
    max_iter_after_failure: int = 15
    failure_memory: int = 100
    max_iter_soft: int = 500
    max_iter_in: int = 20
    verbose: bool = False
    unconstrained_first: bool = True
    screening: bool = True
    row_tol: float = 1e-6
    soft_penalty: float = 1e6
    eps_infeasible: float = 1e-9

    def __post_init__(self) -> None:
        for name, low in (("max_iter", 1), ("max_iter_after_failure", 1), ("max_iter_in", 1),
                          ("max_iter_soft", 1), ("failure_memory", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"QPSettings.{name} must be an integer >= {low}, got {value!r}")
        for name in ("eps_abs", "row_tol", "soft_penalty", "eps_infeasible"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"QPSettings.{name} must be a finite number > 0, got {value!r}")


def _configure(qp, s: QPSettings) -> None:
    st = qp.settings
    st.eps_abs, st.eps_rel = s.eps_abs, s.eps_rel
    st.max_iter, st.verbose = s.max_iter, s.verbose
    st.max_iter_in = s.max_iter_in
    st.eps_primal_inf = st.eps_dual_inf = s.eps_infeasible
    st.initial_guess = _PROXQP.InitialGuess.WARM_START


class CondensedQP:
    """Builds, updates and solves the condensed MPC QP for fixed sizes.

    Parameters
    ----------
    nx, nu, Np : int
        State and input sizes, horizon.
    Q : ndarray, shape (nx, nx)
        Stage weight on ``e``.
    R : ndarray, shape (nu, nu)
        Stage weight on ``δu``.
    settings : QPSettings
    row_map : ndarray, shape (nr, nx), optional
        The constrained combinations of each stage's error (default: the error itself,
        ``nr = nx``); e.g. the braking rows ``v + c q`` stacked under the identity.
    """

    def __init__(self, nx: int, nu: int, Np: int, Q: np.ndarray, R: np.ndarray,
                 settings: QPSettings | None = None, row_map: np.ndarray | None = None) -> None:
        self.nx, self.nu, self.Np = nx, nu, Np
        self.n = n = Np * nu
        self.row_map = np.eye(nx) if row_map is None else np.asarray(row_map, dtype=float)
        self.nr = nr = self.row_map.shape[0]
        self._identity_rows = row_map is None
        self.n_in = Np * nr
        self.settings = s = settings or QPSettings()
        # objective scaling: unit mean diagonal for the input weight keeps ProxQP's
        # absolute tolerance meaningful whatever the user's units
        self._scale = 1.0 / max(float(np.mean(np.diag(R))), 1e-300)
        self.Qstack = np.repeat((Q * self._scale)[None], Np, axis=0)  # last block: H
        self.Rbar = np.kron(np.eye(Np), R * self._scale)
        self._make_solvers()
        self.screening = s.screening
        self.row_tol = s.row_tol
        self.used_full = False
        self.used_unconstrained = False
        self.used_soft = False
        self.slack = 0.0
        self.x = np.zeros(n)
        self.G = np.zeros((Np * nx, n))
        self.E_free = np.zeros(Np * nx)
        self.C_rows = self.G if self._identity_rows else np.zeros((self.n_in, n))
        self.E_rows = self.E_free if self._identity_rows else np.zeros(self.n_in)
        self.C_term = np.zeros((nx, n))
        self._C_full = np.zeros((self.n_in + nx, n))
        self._C_red = np.zeros((nr + nx, n))

    def set_terminal_weight(self, H: np.ndarray) -> None:
        """Use ``H`` [same units as Q] as the weight of the last predicted error."""
        self.Qstack[-1] = H * self._scale

    def set_weights(self, R: np.ndarray, H: np.ndarray) -> None:
        """Use the stage input weight ``R`` and the terminal weight ``H`` from the next
        :meth:`condense` on (the objective's scale stays the one set at construction)."""
        self.Rbar[:] = np.kron(np.eye(self.Np), R * self._scale)
        self.set_terminal_weight(H)

    def _make_solvers(self) -> None:
        n, nx = self.n, self.nx
        self.qp = _PROXQP.dense.QP(n, 0, self.n_in + nx, box_constraints=True)
        self.qp_reduced = _PROXQP.dense.QP(n, 0, self.nr + nx, box_constraints=True)
        for qp in (self.qp, self.qp_reduced):
            _configure(qp, self.settings)
        self._soft = None
        self._max_iter_now = self.settings.max_iter
        self._initialised = [False, False]

    def reset(self) -> None:
        """Drop the last solution and ProxQP's state (its penalty parameters adapt during
        a run): a run after ``reset`` repeats the first exactly."""
        self.x = np.zeros(self.n)
        self._make_solvers()

    def set_max_iter(self, k: int) -> None:
        """ProxQP's iteration limit for the next hard solves (the reduced and the full QP;
        the soft QP keeps ``settings.max_iter_soft``)."""
        if k == self._max_iter_now:
            return
        self._max_iter_now = k
        for qp in (self.qp, self.qp_reduced):
            qp.settings.max_iter = k

    def condense(self, A: np.ndarray, B: np.ndarray, D: np.ndarray, e0: np.ndarray,
                 V_inv: np.ndarray | None = None) -> None:
        """Form ``G``, ``E_free``, the terminal rows and the objective.

        Parameters
        ----------
        A : ndarray, shape (Np, nx, nx)
        B : ndarray, shape (Np, nx, nu)
        D : ndarray, shape (Np, nx)
            Stage models ``e_{j+1} = A_j e_j + B_j δu_j + D_j``.
        e0 : ndarray, shape (nx,)
        V_inv : ndarray, shape (nx, nx), optional
            Rows of the terminal set (``C_f = V_inv G_{Np}``).
        """
        nx, nu, Np = self.nx, self.nu, self.Np
        self._stages = (A, B, D, e0)
        G = self.G
        E = self.E_free
        G[:nx, :nu] = B[0]
        G[:nx, nu:] = 0.0
        E[:nx] = A[0] @ e0 + D[0]
        for i in range(1, Np):
            r0, r1 = i * nx, (i + 1) * nx
            np.matmul(A[i], G[r0 - nx : r0, : i * nu], out=G[r0:r1, : i * nu])
            G[r0:r1, i * nu : (i + 1) * nu] = B[i]
            G[r0:r1, (i + 1) * nu :] = 0.0
            E[r0:r1] = A[i] @ E[r0 - nx : r0] + D[i]
        QG = np.matmul(self.Qstack, G.reshape(Np, nx, Np * nu)).reshape(Np * nx, Np * nu)
        self.H = G.T @ QG
        self.H += self.Rbar
        self.g = QG.T @ E
        if V_inv is not None:
            np.matmul(V_inv, G[-nx:], out=self.C_term)
        if not self._identity_rows:
            nr = self.nr
            np.matmul(self.row_map, G.reshape(Np, nx, Np * nu),
                      out=self.C_rows.reshape(Np, nr, Np * nu))
            np.matmul(E.reshape(Np, nx), self.row_map.T, out=self.E_rows.reshape(Np, nr))

    def solve(self, l: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
              warm_x: np.ndarray, lt: np.ndarray | None = None,
              ut: np.ndarray | None = None) -> tuple[bool, int]:
        """Solve with state-row bounds ``l, u`` (shape (Np nr,), on the rows
        ``C_rows δU``), terminal-row bounds
        ``lt, ut`` (shape (nx,); None: no terminal constraint) and the input box
        ``lb, ub`` (shape (Np nu,)), warm-started at ``warm_x``.

        Constraint screening: the QP is first solved with only the last stage's rows
        (terminal set and final state bounds) and the input box, which is several times
        cheaper; if that solution satisfies every state row (within ``row_tol``) it is
        also the solution of the full QP, since a relaxation's optimum that is feasible
        for the original problem is optimal for it. Otherwise the full QP is solved.

        With ``settings.unconstrained_first`` the unconstrained minimiser is tried before
        either (:meth:`_unconstrained`; 0 iterations).

        Returns ``(ok, iterations)``; ``ok`` means solved with a finite solution.
        :attr:`used_unconstrained` and :attr:`used_full` tell what gave the solution.
        """
        nx, nr = self.nx, self.nr
        self.used_unconstrained = False
        if self.settings.unconstrained_first and self._unconstrained(l, u, lb, ub, lt, ut):
            self.used_unconstrained = True
            self.used_full = False
            return True, 0
        if lt is None:
            lt = np.full(nx, -INF)
            ut = np.full(nx, INF)
        iters = 0
        G = self.C_rows
        if self.screening:
            C = self._C_red
            C[:nr] = G[-nr:]
            C[nr:] = self.C_term
            ok, it = self._run(self.qp_reduced, 0, C, np.concatenate([l[-nr:], lt]),
                               np.concatenate([u[-nr:], ut]), lb, ub, warm_x)
            iters += it
            if ok and self._rows_inside(self.x, l, u):
                self.used_full = False
                return True, iters
        C = self._C_full
        C[: self.n_in] = G
        C[self.n_in :] = self.C_term
        ok, it = self._run(self.qp, 1, C, np.concatenate([l, lt]), np.concatenate([u, ut]),
                           lb, ub, warm_x)
        self.used_full = True
        return ok, iters + it

    def riccati(self) -> np.ndarray | None:
        r"""The unconstrained minimiser ``−H⁻¹ g`` of the last condensed QP without ``H``: the
        Riccati recursion of the same LQ problem over the stages (O(Np); the compiled step
        runs the backward pass in ``prepare()``).

        With the cost-to-go ``V_{j+1}(e) = ½ eᵀPe + pᵀe`` (``V_Np = 0``), ``S = Q_j + P``:
        ``δu_j = K_j e_j + k_j``, ``K_j = −(R + BᵀSB)⁻¹ BᵀSA``,
        ``k_j = −(R + BᵀSB)⁻¹ (BᵀSD + Bᵀp)``; then ``P ← A_clᵀ S A_cl + K_jᵀRK_j`` and
        ``p ← A_clᵀ(S c + p) + K_jᵀR k_j`` with ``A_cl = A + BK_j``, ``c = Bk_j + D``.

        Returns ``δU``, shape (Np nu,), or None when a stage's ``R + BᵀSB`` is not positive
        definite.
        """
        A, B, D, e0 = self._stages
        nx, nu, Np = self.nx, self.nu, self.Np
        R = self.Rbar[:nu, :nu]
        P = np.zeros((nx, nx))
        p = np.zeros(nx)
        K = np.empty((Np, nu, nx))
        k = np.empty((Np, nu))
        for j in range(Np - 1, -1, -1):
            S = self.Qstack[j] + P
            SB = S @ B[j]
            try:
                L = np.linalg.cholesky(R + B[j].T @ SB)
            except np.linalg.LinAlgError:
                return None
            K[j] = -cho_solve((L, True), SB.T @ A[j], check_finite=False)
            k[j] = -cho_solve((L, True), SB.T @ D[j] + B[j].T @ p, check_finite=False)
            Acl = A[j] + B[j] @ K[j]
            c = B[j] @ k[j] + D[j]
            Pt = Acl.T @ (S @ Acl) + K[j].T @ (R @ K[j])
            P = 0.5 * (Pt + Pt.T)
            p = Acl.T @ (S @ c + p) + K[j].T @ (R @ k[j])
        x = np.empty(Np * nu)
        e = e0
        for j in range(Np):
            du = K[j] @ e + k[j]
            x[j * nu:(j + 1) * nu] = du
            e = A[j] @ e + B[j] @ du + D[j]
        return x

    def _unconstrained(self, l, u, lb, ub, lt, ut) -> bool:
        """The unconstrained minimiser kept in :attr:`x` if it satisfies ``lb ≤ x ≤ ub``
        and ``lt ≤ C_f x ≤ ut`` exactly and every state row within ``row_tol`` (the
        screened solution's test); False otherwise (also when ``H`` is not positive
        definite or ``x`` is not finite).

        Here by the Cholesky factor of the condensed ``H`` (two LAPACK calls: cheaper in
        numpy than :meth:`riccati`'s loop over the stages); the compiled step uses the
        recursion, so the parity tests of the two steps hold it against this independent
        solve."""
        try:
            L = np.linalg.cholesky(self.H)
        except np.linalg.LinAlgError:
            return False
        x = -cho_solve((L, True), self.g, check_finite=False)
        if not bool(((x >= lb) & (x <= ub)).all()):
            return False
        if lt is not None:
            t = self.C_term @ x
            if not bool(((t >= lt) & (t <= ut)).all()):
                return False
        if not self._rows_inside(x, l, u):
            return False
        self.x = x
        return True

    def _rows_inside(self, x: np.ndarray, l: np.ndarray, u: np.ndarray) -> bool:
        """Every state row of the plan ``x`` within ``[l, u]`` up to ``row_tol``."""
        rows = self.C_rows @ x
        tol = self.row_tol
        return bool(((rows >= l - tol) & (rows <= u + tol)).all())

    def _run(self, qp, which: int, C, l, u, lb, ub, warm_x) -> tuple[bool, int]:
        if not self._initialised[which]:
            qp.init(self.H, self.g, None, None, C, l, u, lb, ub)
            self._initialised[which] = True
        else:
            qp.update(H=self.H, g=self.g, C=C, l=l, u=u, l_box=lb, u_box=ub)
        qp.solve(warm_x, None, None)
        res = qp.results
        ok = res.info.status == SOLVED and bool(np.isfinite(res.x).all())
        if ok:
            self.x = res.x
        return ok, int(res.info.iter)

    def solve_soft(self, l: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                   warm_x: np.ndarray, row_scale: np.ndarray) -> tuple[bool, int]:
        r"""Exact-penalty soft version: ``l − σ s ≤ C_rows δU ≤ u + σ s``, ``s ≥ 0``, cost
        ``+ ρ s`` with ``σ = row_scale`` (shape (Np nr,)). Feasible whenever the input box
        is; when the hard QP is feasible and ``ρ`` exceeds its multipliers' norm, ``s = 0``
        and the solutions agree. Sets :attr:`slack` (``s``, in units of ``σ``)."""
        n, m = self.n, self.n_in
        if self._soft is None:
            # PrimalDualLDLT: ProxQP's automatic choice (PrimalLDLT for 2m > n + 1 rows)
            # took twice as long on the campaign's soft QPs (UR5, 61 x 360: 20 vs 10 ms)
            self._soft = _PROXQP.dense.QP(n + 1, 0, 2 * m, True, _PROXQP.dense.HessianType.Dense,
                                          _PROXQP.dense.DenseBackend.PrimalDualLDLT)
            _configure(self._soft, self.settings)
            self._soft.settings.max_iter = min(self.settings.max_iter,
                                               self.settings.max_iter_soft)
            self._soft_init = False
        H = np.zeros((n + 1, n + 1))
        H[:n, :n] = self.H
        H[n, n] = 1e-6
        g = np.concatenate([self.g, [self.settings.soft_penalty]])
        C = np.zeros((2 * m, n + 1))
        C[:m, :n] = self.C_rows
        C[:m, n] = -row_scale
        C[m:, :n] = self.C_rows
        C[m:, n] = row_scale
        lo = np.concatenate([np.full(m, -INF), l])
        hi = np.concatenate([u, np.full(m, INF)])
        lbs = np.concatenate([lb, [0.0]])
        ubs = np.concatenate([ub, [INF]])
        qp = self._soft
        if not self._soft_init:
            qp.init(H, g, None, None, C, lo, hi, lbs, ubs)
            self._soft_init = True
        else:
            qp.update(H=H, g=g, C=C, l=lo, u=hi, l_box=lbs, u_box=ubs)
        qp.solve(np.concatenate([warm_x, [0.0]]), None, None)
        res = qp.results
        ok = res.info.status == SOLVED and bool(np.isfinite(res.x).all())
        if ok:
            self.x = res.x[:n].copy()
            self.slack = float(res.x[n])
        self.used_soft = ok
        return ok, int(res.info.iter)

    def predicted_errors(self, dU: np.ndarray) -> np.ndarray:
        """``E = G δU + E_free`` as shape (Np, nx)."""
        return (self.G @ dU + self.E_free).reshape(self.Np, self.nx)

    def terminal_error(self, dU: np.ndarray) -> np.ndarray:
        """The last predicted error ``e(k+Np|k)``, shape (nx,)."""
        nx = self.nx
        return self.G[-nx:] @ dU + self.E_free[-nx:]
