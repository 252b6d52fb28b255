r"""Online estimation of an arm's inertial parameters and of a torque bias.

Over one sample ``[t_k, t_{k+1})`` with the torque ``τ_k`` held, the dynamics averaged
over the sample are, to second order in ``T_s``,

.. math::

    Y(\bar q, \bar v, \bar a)\,\pi = \tau_k + w_k, \qquad
    \bar q = \tfrac{q_k + q_{k+1}}2,\; \bar v = \tfrac{v_k + v_{k+1}}2,\;
    \bar a = \tfrac{v_{k+1} - v_k}{T_s},

with Pinocchio's joint-torque regressor ``Y`` and ``w`` what the rigid-body model does not
explain (friction, disturbances). The estimator splits ``π`` into the **adapted** bodies
``π_S`` (a setting: the last link, which carries any payload, by default) and the rest,
kept at their nominal values, and estimates ``θ = [π_S; b]`` from

.. math::

    y_k = \tau_k - Y_{\bar S}\,\pi_{\bar S} = [\,Y_S \;\; I\,]\,\theta + \text{noise},
    \qquad b = -w \ (\text{the torque bias the feedforward adds}),

by recursive least squares with **one forgetting factor per group** (Vahidi, Stefanopoulou
& Peng 2005): ``λ_π = 1 − T_s/T_π`` for the parameters (memory ``T_π``, slow: a payload is
held for seconds) and ``λ_b = 1 − T_s/T_b`` for the bias (fast). The covariance is capped
at its prior (``P_ii ≤ P_0,ii`` by a congruence that keeps it positive definite), so a
direction the reference does not excite does not wind up — the estimator is excitation
aware: where ``Y`` carries no information the estimate and its covariance stay put.

**Physical consistency by construction.** Each adapted body is estimated in the
log-Cholesky coordinates ``φ`` of its pseudo-inertia
(:class:`~aprmpc.model.inertial.CholeskyInertia`), ``π_b = π_b(φ)``: every estimate has a
positive mass and a positive-definite inertia satisfying the triangle inequalities. The
update is the extended (linearised) form of the RLS step, with ``∂π/∂φ`` analytic. (An
estimate in ``π`` projected onto the consistent set after each step was tried first: the
projection moves the estimate along directions the data pins down, the next residual
pushes back through the weakly excited ones, and the loop diverged within 10 steps on
the paper's arm.) The bias is clipped to ``±b̄``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..model.inertial import N_PARAMS, CholeskyInertia, all_parameters, body_columns


class InertialEstimator:
    """RLS estimate of chosen bodies' inertial parameters plus a joint-torque bias.

    Parameters
    ----------
    model : pinocchio.Model
        Nominal model (not modified; the regressor is kinematic).
    joint_ids : sequence of int
        Bodies whose parameters adapt (Pinocchio joint indices, 1-based); empty: bias only.
    Ts : float
        Sampling time [s].
    memory : float
        ``T_π`` [s] of the parameters' forgetting.
    bias : bool
        Estimate the bias ``b``.
    bias_memory : float
        ``T_b`` [s] of the bias' forgetting.
    bias_bound : ndarray, shape (nv,)
        ``b̄`` [N·m].
    noise : ndarray, shape (nv,)
        Standard deviation of the regression's residual per joint [N·m] (relative weights
        of the joints; with forgetting, the overall scale only sets the first steps).
    prior_mass : ndarray, shape (len(joint_ids),)
        Mass scale ``m_ref`` [kg] of each adapted body: the log-Cholesky coordinates are
        normalised by it, and their prior standard deviation is ``prior_std``.
    length : ndarray, shape (len(joint_ids),)
        Length scale ``ℓ`` [m] of each adapted body.
    bias_prior : ndarray, shape (nv,)
        Prior standard deviation of the bias [N·m].
    prior_std : float
        Prior standard deviation of each log-Cholesky coordinate.
    """

    def __init__(self, model: pin.Model, joint_ids, Ts: float, *, memory: float = 1.0,
                 bias: bool = True, bias_memory: float = 0.1, bias_bound: np.ndarray,
                 noise: np.ndarray, prior_mass: np.ndarray, length: np.ndarray,
                 bias_prior: np.ndarray, prior_std: float = 1.0) -> None:
        self.model, self.data = model, model.createData()
        self.joint_ids = tuple(int(j) for j in joint_ids)
        n = model.nv
        self.n, self.Ts = n, float(Ts)
        for name, val in (("memory", memory), ("bias_memory", bias_memory)):
            if not (np.isfinite(val) and val >= Ts):
                raise ValueError(f"{name} must be >= Ts ({Ts} s), got {val}")
        self.cols = body_columns(self.joint_ids) if self.joint_ids else np.zeros(0, int)
        nb = model.njoints - 1
        self.rest = np.setdiff1d(np.arange(N_PARAMS * nb), self.cols)
        self.pi_all0 = all_parameters(model)
        self.pi0 = self.pi_all0[self.cols].copy()
        self.p = len(self.cols)
        self.has_bias = bool(bias)
        self.m = self.p + (n if bias else 0)
        self.bias_bound = np.asarray(bias_bound, dtype=float)
        self.bodies = [CholeskyInertia(float(prior_mass[k]), float(length[k]))
                       for k in range(len(self.joint_ids))]
        self.phi0 = np.concatenate([b.to_coordinates(self.pi0[N_PARAMS * k : N_PARAMS * (k + 1)])
                                    for k, b in enumerate(self.bodies)]) if self.p else np.zeros(0)
        lam = np.concatenate([np.full(self.p, 1.0 - Ts / memory),
                              np.full(n if bias else 0, 1.0 - Ts / bias_memory)])
        self._forget = 1.0 / np.sqrt(lam)
        std = np.concatenate([np.full(self.p, float(prior_std)),
                              np.asarray(bias_prior, dtype=float) if bias else np.zeros(0)])
        self.P0 = np.diag(std**2)
        self._p0_diag = std**2
        self.R = np.diag(np.asarray(noise, dtype=float) ** 2)
        self._H = np.zeros((n, self.m))
        if bias:
            self._H[:, self.p :] = np.eye(n)
        self.reset()

    def reset(self) -> None:
        """Back to the nominal parameters, zero bias and the prior covariance."""
        self.theta = np.concatenate([self.phi0, np.zeros(self.n if self.has_bias else 0)])
        self.P = self.P0.copy()
        self.updates = 0
        self.last_residual = np.zeros(self.n)
        self._refresh()

    def _refresh(self) -> None:
        """Parameters ``π`` and ``∂π/∂φ`` of the current coordinates."""
        pis, jac = [], np.zeros((self.p, self.p))
        for k, body in enumerate(self.bodies):
            sl = slice(N_PARAMS * k, N_PARAMS * (k + 1))
            pi_b, d = body.parameters(self.theta[sl])
            pis.append(pi_b)
            jac[sl, sl] = d
        self._pi = np.concatenate(pis) if pis else np.zeros(0)
        self._dpi = jac

    @property
    def pi(self) -> np.ndarray:
        """Estimate of the adapted bodies' parameters, shape (10·len(joint_ids),); always
        physically consistent."""
        return self._pi

    @property
    def bias(self) -> np.ndarray:
        """Estimated torque bias ``b`` [N·m], shape (nv,) (zeros without one)."""
        return self.theta[self.p :] if self.has_bias else np.zeros(self.n)

    def regressor(self, x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Y, τ_known)`` of the sample from state ``x0`` to ``x1``: the full regressor
        at the midpoint (shape (nv, 10·nbodies)) and the torque of the fixed bodies."""
        n = self.n
        q = 0.5 * (x0[:n] + x1[:n])
        v = 0.5 * (x0[n:] + x1[n:])
        a = (x1[n:] - x0[n:]) / self.Ts
        Y = pin.computeJointTorqueRegressor(self.model, self.data, q, v, a)
        return Y, Y[:, self.rest] @ self.pi_all0[self.rest]

    def update(self, x0: np.ndarray, x1: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """One (extended) RLS step with the sample ``x0 → x1`` under torque ``tau`` [N·m].

        Returns the a-priori torque residual ``y − Y_S π̂ − b̂`` [N·m], shape (nv,).
        """
        Y, known = self.regressor(x0, x1)
        p = self.p
        H = self._H
        YS = Y[:, self.cols]
        resid = tau - known - YS @ self._pi
        if self.has_bias:
            resid -= self.theta[p:]
        if p:
            H[:, :p] = YS @ self._dpi
        theta, P = self.theta, self.P
        PH = P @ H.T
        S = H @ PH + self.R
        G = np.linalg.solve(S, PH.T).T  # gain, (m, n)
        theta += G @ resid
        P -= G @ PH.T
        f = self._forget
        P *= np.multiply.outer(f, f)
        d = np.diag(P)
        over = d > self._p0_diag
        if over.any():
            s = np.where(over, np.sqrt(self._p0_diag / np.maximum(d, 1e-300)), 1.0)
            P *= np.multiply.outer(s, s)
        P[:] = 0.5 * (P + P.T)
        if self.has_bias:
            b = theta[p:]
            np.clip(b, -self.bias_bound, self.bias_bound, out=b)
        if p:
            self._refresh()
        self.updates += 1
        self.last_residual = resid
        return resid

    def masses(self) -> np.ndarray:
        """Estimated mass of each adapted body [kg], shape (len(joint_ids),)."""
        return self._pi[::N_PARAMS].copy()
