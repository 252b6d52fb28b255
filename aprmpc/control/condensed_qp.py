r"""The nominal MPC problem (paper eqs. 28-33) in condensed form, solved by dense ProxQP.

Error coordinates ``e = x - x_r`` and inputs ``δu = u - u_ff`` with the affine model
``e_{j+1} = Â e_j + B̂ δu_j + D_j`` give the stacked prediction
``E = G δU + E_free`` with ``G`` block lower-triangular (blocks ``Â^{i-j} B̂``) and
``E_free = Φ e_0 + Ψ vec(D)``. The QP in ``δU ∈ R^{Np nu}`` is

.. math::

    \min_{\delta U} \tfrac12 \delta U^\top (G^\top \bar Q G + \bar R)\,\delta U
        + (G^\top \bar Q E_{free})^\top \delta U
    \quad\text{s.t.}\quad l \le G\,\delta U \le u, \quad l_b \le \delta U \le u_b

with ``Q̄ = blkdiag(Q, …, Q, H)``, the state (and terminal-set) bounds as the rows of
``G`` and the input bounds as ProxQP box constraints. The QP object is built once;
every step updates its matrices in place and warm-starts from the shifted solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import proxsuite

_PROXQP = proxsuite.proxqp
SOLVED = _PROXQP.PROXQP_SOLVED


@dataclass
class QPSettings:
    """ProxQP settings used by the MPC.

    Attributes
    ----------
    eps_abs : float
        Absolute primal/dual residual tolerance (on the objective-scaled problem).
    max_iter : int
        Outer iteration limit; reaching it counts as a failure.
    max_iter_in : int
        Inner iterations per outer one (ProxQP's default, 1500, let one infeasible step
        run for minutes).
    screening : bool
        Solve without the state rows of stages 1..Np-1 first and keep that solution when
        it satisfies them (exact; see :meth:`CondensedQP.solve`).
    row_tol : float
        Violation of a state row [rad or rad/s] still accepted from the screened QP.
    """

    eps_abs: float = 1e-6
    eps_rel: float = 0.0
    max_iter: int = 500
    max_iter_in: int = 20
    verbose: bool = False
    screening: bool = True
    row_tol: float = 1e-6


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
    """

    def __init__(self, nx: int, nu: int, Np: int, Q: np.ndarray, R: np.ndarray,
                 settings: QPSettings | None = None) -> None:
        self.nx, self.nu, self.Np = nx, nu, Np
        self.n = n = Np * nu
        self.n_in = Np * nx
        self.settings = settings or QPSettings()
        # objective scaling: unit mean diagonal for the input weight keeps ProxQP's
        # absolute tolerance meaningful whatever the user's units
        self._scale = 1.0 / max(float(np.mean(np.diag(R))), 1e-300)
        self.Qstack = np.repeat((Q * self._scale)[None], Np, axis=0)  # last block: H
        self.Rbar = np.kron(np.eye(Np), R * self._scale)
        # block-Toeplitz gather index: block (i, j) is power i - j, or the zero block Np
        i, j = np.meshgrid(np.arange(Np), np.arange(Np), indexing="ij")
        tidx = np.where(i >= j, i - j, Np)
        # flat gather index of Psi (Np nx, Np nx) into the stacked powers (Np + 1, nx, nx)
        a, b = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
        flat = tidx[:, None, :, None] * nx * nx + a[None, :, None, :] * nx + b[None, :, None, :]
        self._psi_idx = flat.reshape(Np * nx, Np * nx)
        self._psi = np.zeros((Np * nx, Np * nx))
        self._pow = np.zeros((Np + 1, nx, nx))  # A^0..A^{Np-1}, and a zero block at Np
        self._pow[0] = np.eye(nx)
        self.qp = _PROXQP.dense.QP(n, 0, self.n_in, box_constraints=True)
        self.qp_reduced = _PROXQP.dense.QP(n, 0, nx, box_constraints=True)
        for qp in (self.qp, self.qp_reduced):
            s = qp.settings
            s.eps_abs, s.eps_rel = self.settings.eps_abs, self.settings.eps_rel
            s.max_iter, s.verbose = self.settings.max_iter, self.settings.verbose
            s.max_iter_in = self.settings.max_iter_in
            s.initial_guess = _PROXQP.InitialGuess.WARM_START
        self.screening = self.settings.screening
        self.row_tol = self.settings.row_tol
        self.used_full = False
        self._initialised = [False, False]
        self.x = np.zeros(n)
        self.G = np.zeros((self.n_in, n))
        self.E_free = np.zeros(self.n_in)

    def set_terminal_weight(self, H: np.ndarray) -> None:
        """Use ``H`` [same units as Q] as the weight of the last predicted error."""
        self.Qstack[-1] = H * self._scale

    def reset(self) -> None:
        """Drop the last solution."""
        self.x = np.zeros(self.n)

    def condense(self, A: np.ndarray, B: np.ndarray, D: np.ndarray, e0: np.ndarray) -> None:
        """Form ``G``, ``E_free`` and the objective for ``(A, B)``, the affine terms
        ``D`` (shape (Np, nx), modified in place) and the initial error ``e0``."""
        nx, nu, Np = self.nx, self.nu, self.Np
        P = self._pow
        P[1] = A
        k = 2
        while k < Np:  # doubling: P[k : k + m] = P[0 : m] @ A^k
            m = min(k, Np - k)
            np.matmul(P[:m], P[k - 1] @ A, out=P[k : k + m])
            k += m
        # Psi: block (i, j) = A^(i-j) for i >= j, else 0
        Psi = self._psi
        np.take(P.reshape(-1), self._psi_idx, out=Psi)
        # G = Psi blkdiag(B); E_free = Psi vec(D) with e0 folded into the first stage
        G = (Psi.reshape(Np * nx * Np, nx) @ B).reshape(Np * nx, Np * nu)
        D[0] += A @ e0
        self.E_free = Psi @ D.ravel()
        self.G = G
        QG = np.matmul(self.Qstack, G.reshape(Np, nx, Np * nu)).reshape(Np * nx, Np * nu)
        self.H = G.T @ QG
        self.H += self.Rbar
        self.g = QG.T @ self.E_free

    def solve(self, l: np.ndarray, u: np.ndarray, lb: np.ndarray, ub: np.ndarray,
              warm_x: np.ndarray) -> tuple[bool, int]:
        """Solve with state-row bounds ``l, u`` (shape (Np nx,)) and input box ``lb, ub``
        (shape (Np nu,)), warm-started at the primal guess ``warm_x``.

        Constraint screening: the QP is first solved with only the last stage's rows
        (terminal set and final state bounds) and the input box, which is several times
        cheaper; if that solution satisfies every state row (within ``row_tol``) it is
        also the solution of the full QP, since a relaxation's optimum that is feasible
        for the original problem is optimal for it. Otherwise the full QP is solved. A
        dual guess shifted like the primal one slowed ProxQP down by orders of magnitude
        in our tests, so the duals start from ProxQP's default.

        Returns ``(ok, iterations)``; ``ok`` means solved with a finite solution.
        :attr:`used_full` tells which QP gave the solution.
        """
        nx = self.nx
        iters = 0
        if self.screening:
            ok, it = self._run(self.qp_reduced, 0, self.G[-nx:], l[-nx:], u[-nx:], lb, ub,
                               warm_x)
            iters += it
            if ok:
                rows = self.G @ self.x
                tol = self.row_tol
                if bool(((rows >= l - tol) & (rows <= u + tol)).all()):
                    self.used_full = False
                    return True, iters
        ok, it = self._run(self.qp, 1, self.G, l, u, lb, ub, warm_x)
        self.used_full = True
        return ok, iters + it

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

    def predicted_errors(self, dU: np.ndarray) -> np.ndarray:
        """``E = G δU + E_free`` as shape (Np, nx)."""
        return (self.G @ dU + self.E_free).reshape(self.Np, self.nx)

    def terminal_error(self, dU: np.ndarray) -> np.ndarray:
        """The last predicted error ``e(k+Np|k)``, shape (nx,)."""
        nx = self.nx
        return self.G[-nx:] @ dU + self.E_free[-nx:]
