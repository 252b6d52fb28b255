r"""The time-varying error model along the reference, one entry per sample, computed once.

For every sample ``m`` of the reference grid ``t_m = t_0 + m T_s`` the table holds the
linearisation of the controller's model at the middle of the sample along the reference
(``x̄_m = (x_r(t_m) + x_r(t_{m+1}))/2``, under the torque the reference needs there: the
sampled map's sensitivity to ``O(T_s³)``) and its zero-order hold,

.. math::

    e_{m+1} = A_m e_m + B_m \delta u_m + D_m, \qquad
    D_m = A_m x_r(t_m) + B_m u_m + d_m - x_r(t_{m+1}),

with ``u_m = RNEA(x̄_m, ā_m)`` of the model (the torque held over the sample),
``(A_m, B_m, d_m)`` the ZOH of ``(A_l, B_l, c)`` (Pinocchio's analytic ABA derivatives)
and ``D_m`` the model's one-step error along the reference (for an exact model it is the
effect of holding the mid-sample torque constant over the sample, of order
``T_s³ ü_ff``). It also holds the ancillary gain ``K_m``, the terminal law's correction
``v_m = −B_{v,m}^{-1} D_{v,m}`` with its residual ``D'_m = D_m + B_m v_m``, the input
tightening of every stage, the certificate of the ancillary closed loop
(``|V^{-1}(A_m + B_m K_m − Ā)V|``, the position-row residual of an acceleration held over
the sample, the effective acceleration bound) and, for a physically adaptive controller,
the torque regressor columns ``Y_m`` of the adapted bodies (so the feedforward with the
current estimate is ``u_m = τ_rest,m + Y_m π̂``).

A step of the controller hands out views of the rows ``k .. k + Np`` and computes only
the one entry that enters the window; the rows live in a sliding buffer, so memory stays
bounded on long runs. When the model changes (a new inertial estimate) the rows not yet
used can be recomputed with :meth:`ModelTable.invalidate`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..model.discretize import ZOHDiscretizer
from ..model.reference import Reference
from .ancillary import InertiaShapedGain
from .tube import TubeTerms


class ModelTable:
    """Sliding table of the LTV error model on the sampling grid.

    Parameters
    ----------
    model : pinocchio.Model
        The controller's own model (its inertias may be updated by an estimator).
    reference : Reference
        The (projected) reference the controller tracks.
    Ts : float
        Sampling time [s].
    Np : int
        Horizon.
    gain : InertiaShapedGain
    a_bar : ndarray, shape (nv,)
        Declared disturbance set ``ā`` [rad/s²] (for the certificate of each entry).
    regressor_cols : ndarray of int or None
        Regressor columns of the adapted bodies (None: no physical adaptation).
    block : int
        Reference samples evaluated per vectorised call.
    """

    def __init__(self, model: pin.Model, reference: Reference, Ts: float, Np: int,
                 gain: InertiaShapedGain, a_bar: np.ndarray,
                 regressor_cols: np.ndarray | None = None, block: int = 256) -> None:
        self.model, self.data = model, model.createData()
        self.reference, self.Ts, self.Np = reference, float(Ts), int(Np)
        self.gain, self.a_bar = gain, np.asarray(a_bar, dtype=float)
        #: ideal tube terms for the input tightening of each stage (None: no tightening)
        self.tube: TubeTerms | None = None
        #: called with the row index after every row is computed (the controller's checks)
        self.on_row = None
        #: the row math in C++ (``aprmpc._hotpath.TableRows``, see
        #: :func:`aprmpc.control.hotpath.row_kernel`), or None: :meth:`_compute` in Python
        self.kernel = None
        self.cols = regressor_cols
        n = model.nv
        self.n, self.nx = n, 2 * n
        self.p = 0 if regressor_cols is None else len(regressor_cols)
        self.block = max(int(block), 4 * (Np + 2))
        self.cap = 4 * self.block
        self.zoh = ZOHDiscretizer(2 * n, n, Ts)
        self._A_l = np.zeros((2 * n, 2 * n))
        self._A_l[:n, n:] = np.eye(n)
        self._B_l = np.zeros((2 * n, n))
        self._alloc()
        self.reset(0.0)

    def _alloc(self) -> None:
        cap, n, nx, N = self.cap, self.n, self.nx, self.Np
        self.xr = np.zeros((cap, nx))
        self.acc = np.zeros((cap, n))
        self.u = np.zeros((cap, n))           # RNEA of the model at tabulation
        self.tau_rest = np.zeros((cap, n))    # u minus the adapted bodies' part
        self.Y = np.zeros((cap, n, self.p))
        self.A = np.zeros((cap, nx, nx))
        self.B = np.zeros((cap, nx, n))
        self.D = np.zeros((cap, nx))
        self.K = np.zeros((cap, n, nx))
        self.v_term = np.zeros((cap, n))
        self.D_res = np.zeros((cap, nx))
        self.u_tight = np.zeros((cap, N + 2, n))
        self.delta_A = np.zeros((cap, nx, nx))
        self.delta_B = np.zeros((cap, nx))
        self.a_eff = np.zeros((cap, n))
        self.Minv = np.zeros((cap, n, n))
        self.term_ok = np.zeros(cap, dtype=bool)

    def reset(self, t0: float) -> None:
        """Forget every row; the grid starts at ``t0`` [s]."""
        self.t0 = float(t0)
        self.base = 0      # grid index of row 0
        self.ref_end = 0   # reference sampled for grid indices < ref_end
        self.end = 0       # model rows computed for grid indices < end
        self.computed = 0  # entries computed since reset (diagnostic)

    # ------------------------------------------------------------------ filling
    def _slide(self, keep_from: int, upto: int) -> None:
        """Make room so that grid indices ``keep_from .. upto`` fit in the buffer."""
        if upto - self.base <= self.cap:
            return
        if keep_from >= self.ref_end:  # nothing worth keeping: restart the buffer there
            self.base = self.ref_end = self.end = keep_from
            if upto - keep_from <= self.cap:
                return
        shift = keep_from - self.base
        if upto - keep_from > self.cap:  # window larger than the buffer: grow it
            old = {k: getattr(self, k) for k in ("xr", "acc", "u", "tau_rest", "Y", "A", "B",
                                                 "D", "K", "v_term", "D_res", "u_tight",
                                                 "delta_A", "delta_B", "a_eff", "Minv",
                                                 "term_ok")}
            self.cap = 2 * (upto - keep_from)
            self._alloc()
            live = max(self.ref_end - keep_from, 0)
            for k, arr in old.items():
                getattr(self, k)[:live] = arr[shift : shift + live]
        else:
            live = max(self.ref_end - keep_from, 0)
            for k in ("xr", "acc", "u", "tau_rest", "Y", "A", "B", "D", "K", "v_term",
                      "D_res", "u_tight", "delta_A", "delta_B", "a_eff", "Minv", "term_ok"):
                arr = getattr(self, k)
                arr[:live] = arr[shift : shift + live]
        self.base = keep_from

    def _sample_reference(self, upto: int) -> None:
        if upto <= self.ref_end:
            return
        new = max(upto - self.ref_end, self.block)
        i0 = self.ref_end
        if i0 + new - self.base > self.cap:
            new = self.cap - (i0 - self.base)
        t = self.t0 + self.Ts * np.arange(i0, i0 + new)
        q, v, a = self.reference.sample(t)
        n = self.n
        r0 = i0 - self.base
        self.xr[r0 : r0 + new, :n] = q
        self.xr[r0 : r0 + new, n:] = v
        self.acc[r0 : r0 + new] = a
        self.ref_end = i0 + new

    def ensure(self, k: int) -> None:
        """Make rows ``k .. k + Np`` available (model) with the reference to ``k + Np + 1``."""
        last = k + self.Np  # last model row needed (terminal law)
        self.prepare(k)
        for m in range(max(self.end, k), last + 1):
            self._compute(m)
        self.end = max(self.end, last + 1)

    def prepare(self, k: int) -> None:
        """Room in the buffer for rows ``k .. k + Np + 1`` and the reference sampled to
        ``k + Np + 1`` (what :meth:`ensure` does before computing rows; the compiled hot path
        calls it when the window needs it)."""
        last = k + self.Np
        if k < self.base:
            self.reset_at(k)
        self._slide(k, last + 2 + self.block)
        self._sample_reference(last + 2)

    def reset_at(self, k: int) -> None:
        """Drop every row and restart the buffer at grid index ``k``."""
        self.base = self.ref_end = self.end = k

    def invalidate(self, from_index: int) -> None:
        """Recompute the rows from ``from_index`` on at the next :meth:`ensure` (after a
        change of the model)."""
        self.end = min(self.end, max(from_index, self.base))

    def _compute(self, m: int) -> None:
        r = m - self.base
        if self.kernel is not None:  # the same row from C++ (tests/test_hotpath.py)
            self.kernel.compute(self, r)
        else:
            self._compute_python(r)
        if self.tube is not None:
            self.u_tight[r] = self.tube.input_terms(self.K[r], self.Np)
        self.computed += 1
        if self.on_row is not None:
            self.on_row(r)

    def _compute_python(self, r: int) -> None:
        """The row's model quantities (everything :meth:`_compute` writes but the tube's
        input terms), in Python: the reference of the C++ row kernel."""
        n = self.n
        x_r = self.xr[r]
        # everything at the middle of the sample along the reference: the held torque is
        # the one the reference needs there, and the sampled map's sensitivity is then
        # exact to O(Ts³) (linearised at the sample's start it is O(Ts² ‖Ȧ_l‖) off, which
        # on the xArm7 was ten times the certified deviation of the closed loop)
        x_mid = 0.5 * (x_r + self.xr[r + 1])
        q, v = x_mid[:n], x_mid[n:]
        a = 0.5 * (self.acc[r] + self.acc[r + 1])
        model, data = self.model, self.data
        u = pin.rnea(model, data, q, v, a)
        self.u[r] = u
        if self.p:
            Yfull = pin.computeJointTorqueRegressor(model, data, q, v, a)
            Y = Yfull[:, self.cols]
            self.Y[r] = Y
            self.tau_rest[r] = u - Y @ _params(model, self.cols)
        else:
            self.tau_rest[r] = u
        ddq_dq, ddq_dv, Minv = pin.computeABADerivatives(model, data, q, v, u)
        A_l, B_l = self._A_l, self._B_l
        A_l[n:, :n] = ddq_dq
        A_l[n:, n:] = ddq_dv
        B_l[n:] = Minv
        c = np.concatenate([v, a]) - A_l @ x_mid - B_l @ u
        A, B, d = self.zoh(A_l, B_l, c)
        self.A[r], self.B[r] = A, B
        self.Minv[r] = Minv
        D = A @ x_r + B @ u + d - self.xr[r + 1]
        self.D[r] = D
        g = self.gain
        K = g.gain(A, B)
        self.K[r] = K
        v_term = -np.linalg.solve(B[n:], D[n:])
        self.v_term[r] = v_term
        self.D_res[r] = D + B @ v_term
        AK = A + B @ K
        # |V^-1 (A_K - Ā) V| bounds the spectral radius too: ρ(A_K) ≤ ρ(|Λ| + that)
        self.delta_A[r] = np.abs(g.V_inv @ (AK - g.A_bar) @ g.V)
        # the acceleration a held over the sample moves the state by Bt_m a = B_m M_m a:
        # velocity rows Ts a' with a' = (Bt_m,v / Ts) a, position rows Ts/2 of that plus
        # a residual of order Ts^3 (into the tube's inflation)
        Bt = B @ np.linalg.inv(Minv)
        ratio = Bt[n:] / self.Ts
        self.a_eff[r] = np.abs(ratio) @ self.a_bar
        resid = np.zeros((2 * n, n))
        resid[:n] = Bt[:n] - 0.5 * self.Ts * Bt[n:]
        self.delta_B[r] = np.abs(g.V_inv @ resid) @ self.a_bar

    # ------------------------------------------------------------------ views
    def rows(self, k: int, length: int) -> slice:
        """Row slice of grid indices ``k .. k + length - 1``."""
        r = k - self.base
        return slice(r, r + length)


def _params(model: pin.Model, cols: np.ndarray) -> np.ndarray:
    """Current parameters of the regressor columns ``cols`` (whole bodies)."""
    joints = sorted({int(c) // 10 + 1 for c in cols})
    return np.concatenate([model.inertias[j].toDynamicParameters() for j in joints])
