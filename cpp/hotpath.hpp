// RobustAdaptiveMPC._step (and Controller.step around it) in one C++ call, for the
// estimators "physical", "bias" and "none". The Python controller stays the owner of
// everything a user or a test looks at: the model table's numpy arrays are written in place,
// the estimate, the plan and the diagnostics are mirrored into its attributes after every
// step. aprmpc/control/hotpath.py builds the spec (the quantities certified at reset) and
// attaches an instance to the controller.
#pragma once
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <array>
#include <chrono>
#include <memory>
#include <string>

#include "condense.hpp"
#include "dynamics.hpp"
#include "estimator.hpp"
#include "kernels.hpp"
#include "qp.hpp"
#include "row.hpp"

namespace nb = nanobind;

namespace hp {

using Arr = nb::ndarray<double, nb::c_contig, nb::device::cpu>;
using MaskArr = nb::ndarray<bool, nb::c_contig, nb::device::cpu>;
using CMaskArr = nb::ndarray<const bool, nb::c_contig, nb::device::cpu>;
using BoolArr = nb::ndarray<bool, nb::c_contig, nb::device::cpu>;

// the numpy arrays of the Python ModelTable (re-fetched when it reallocates)
struct TableArrays {
  Arr xr, acc, u, tau_rest, Y, A, B, D, K, v_term, D_res, u_tight, delta_A, delta_B, a_eff, Minv;
  BoolArr term_ok;
  long cap = 0;
};

struct QPCall {  // one ProxQP call, recorded for the benchmark's replay (capture mode)
  int which;     // 0 reduced, 1 full, 2 soft
  bool init;
  RowMat H, C;
  Vec g, l, u, lb, ub, warm;
};

class Hotpath {
 public:
  explicit Hotpath(nb::dict spec);
  ~Hotpath();

  // Controller.step: the same checks; an unusual call (another type, a repeated or earlier
  // t, an implausible measurement) is handed to the Python Controller.step unchanged
  nb::object step(nb::handle t, nb::handle x);
  // RobustAdaptiveMPC._step on a validated state
  nb::object core(double t, nb::handle x);
  // the preparation of the next step (the real-time iteration's preparation phase): the
  // model rows of the next window and what needs no measurement — the Riccati gains of the
  // unconstrained minimiser (QPSettings.unconstrained_first), else the condensed matrices
  // G, C, H; the next step then computes only what needs e0 (E_free, g, the rollout), unless
  // the estimate's refresh recomputed rows of the window (then it computes all of it). The
  // values are the same either way. No-op before the first step and in capture mode.
  void prepare();
  // ModelTable rows k .. k + Np (ensure; returns how many rows it computed), and one row
  // (for the tests)
  long ensure(long k);
  void compute_row(long m);
  void compute_row_py(long m);  // compute_row after reading the table's scalars
  void estimator_update(nb::handle x0, nb::handle x1, nb::handle tau);

  // diagnostics
  bool capture = false;
  std::vector<QPCall> calls;
  double solver_ns = 0.0;  // ProxQP time (init/update + solve) of the last step
  long prepared_steps = 0;  // steps that used what prepare() computed
  nb::dict views();        // numpy views of the condensed QP (H, g, C, E_free, ...)
  // the smallest wall time [ns] of one call of a piece of the step, over `reps` calls on the
  // data of the last step (for profiling: the pieces run on their own)
  double bench(const std::string& what, int reps);

  // GC support (the controller holds this object, this object holds the controller)
  int traverse(visitproc visit, void* arg);
  void clear();

 private:
  // ---- configuration (fixed between resets)
  int n_, nq_, nx_, Np_, nr_, pc_, N_;
  double Ts_, t0_;
  bool inertial_, adapt_, has_bias_, tube_, terminal_, soft_, screening_;
  double refresh_tol_, row_tol_, soft_penalty_, tube_lam_;
  std::vector<int> adapt_ids_, table_joints_, table_cols_;
  Vec tau_max_, a_bar_, a_eff_cert_, eps_, delta_B_cert_, hN_, x_lo_, x_hi_, d_cap_, brake_c_;
  Vec beta_, extent_, soft_scale_, bias_tau_, bias_tau2_, pi_scale_, pi0_, plo_, phi_;
  Vec tube_alpha_, tube_beta_, tube_tail_, bias_term_, bias_term_check_;
  RowMat delta_A_cert_, Av_target_, A_bar_, rows_lo_, rows_hi_, row_map_;
  Kron2 V_, Vinv_;
  QPConf qpconf_;

  // ---- Python objects
  nb::object ctrl_, table_, model_obj_, inertial_obj_, controller_step_, tau_tmpl_;
  nb::object last_tau_arr_, last_q_arr_, last_x_arr_, stale_arr_, demand_arr_;
  double* last_x_p_ = nullptr;
  bool* stale_p_ = nullptr;
  bool prev_stale_ = false;             // the last step had a stale joint
  double *tau_tmpl_p_ = nullptr, *last_tau_p_ = nullptr, *last_q_p_ = nullptr, *demand_p_ = nullptr;
  Arr last_dU_, plan_E_, plan_end_, accel_res_, timings_;
  Arr est_theta_, est_P_, est_bstate_, est_pi_, est_resid_, est_guard_;
  TableArrays tab_;
  long base_ = 0, end_ = 0, ref_end_ = 0, block_ = 0, r0_ = 0, changes_seen_ = 0, tripped_seen_ = -1;
  PyTypeObject* ndarray_type_ = nullptr;

  // ---- C++ state
  std::unique_ptr<Dynamics> dyn_;
  std::unique_ptr<Estimator> est_;
  std::unique_ptr<Zoh> zoh_;
  std::unique_ptr<RowKernel> rowk_;
  std::unique_ptr<Condenser> cond_;
  std::unique_ptr<DenseQP> qp_red_, qp_full_, qp_soft_;
  // QPSettings.unconstrained_first: cond_'s Riccati gains are valid; its G, C, H and g are
  // this step's (formed only when ProxQP runs)
  bool gains_ok_ = false, mats_ready_ = false;
  bool used_unconstrained_ = false;  // the last solve() kept the unconstrained minimiser
  long prepared_k_ = -1;  // the window prepare() computed for, -1: none
  bool detune_ = false;   // detuned weights held and not yet in use (guard_detune)
  RowMat detuned_Rs_, detuned_H_;  // objective-scaled
  void detune();
  int troubled_ = 0;  // steps the lower iteration limit still holds (QPSettings.failure_memory)
  int max_iter_now_ = -1;  // the iteration limit the solvers hold (-1: the configured one)
  void set_iteration_limit(int k);
  long k_prev_ = -1;
  int plan_age_;
  bool terminal_next_ = false;
  Vec x_prev_, tau_prev_, x_pred_, x_pred_nom_, last_dU_v_, plan_end_v_, pi_tab_, warm_;
  RowMat Bv_prev_, Minv_prev_, plan_E_v_;
  // work
  RowMat Uff_, Aq_, Av_, Minv_w_, Yfull_, Z_, Epred_;
  Vec e0_, lfull_, ufull_, lb_, ub_, xsol_, tau_, du0_, xbuf_, params_w_, c_w_;
  RowMat Hs_, Cs_;
  // scratch of compute_row / check_row / the step (sized once)
  Vec w_nx_, w_nx2_, w_nx3_, w_n_, w_n2_, w_n3_, ref_w_, xmid_w_, amid_w_, prevx_w_;
  std::array<bool, 64> stale_w_{};  // a mask read from Python
  RowMat w_nxnx_, w_nxnx2_, w_nn_, w_nxn_, w_nnx_, lu_w_;
  std::vector<int> piv_w_;
  Vec gs_, los_, his_, lbs_, ubs_, warms_;
  double slack_ = 0.0;

  // the step after Controller.step's checks; st: the stale joints (n, or null)
  nb::object core_impl(double t, PyObject* info, const bool* st);
  void bind_table();
  void read_table_scalars();
  void set_end(long end);
  void check_row(long r);
  void input_terms(const CMapM& K, double* out);
  void push_estimate(long k);
  void feedforward(long r0);
  void bounds(long r0);
  void set_terminal_bounds(bool enforce);
  bool run_qp(DenseQP& qp, int which, const double* C, const double* l, const double* u,
              const double* lb, const double* ub, const double* H, const double* g,
              const double* warm, int* iters);
  bool solve(int* iters);
  bool unconstrained();       // the unconstrained minimiser into xsol_ if feasible
  bool rows_inside() const;  // every state row of the response Z_ within row_tol
  void ensure_matrices();    // G, C, H of this step's window (for ProxQP)
  bool solve_soft(int* iters);
  void fallback(long k);
  void mirror_estimator();
  long grid_index(double t);
  nb::object new_tau_array();
  const double* tab_A() const { return tab_.A.data() + r0_ * nx_ * nx_; }
  const double* tab_B() const { return tab_.B.data() + r0_ * nx_ * n_; }
  const double* tab_D() const { return tab_.D.data() + r0_ * nx_; }
};

}  // namespace hp
