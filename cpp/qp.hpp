// ProxQP dense objects, as aprmpc.control.condensed_qp drives them from Python: built once
// per reset, `init` on the first solve, `update` (H, g, C, bounds, box) afterwards, solved
// warm-started at a given x. Only qp.cpp includes ProxQP's headers.
#pragma once
#include <memory>

namespace hp {

struct QPConf {
  double eps_abs = 1e-6, eps_rel = 0.0, eps_infeasible = 1e-9;
  int max_iter = 500, max_iter_in = 20, max_iter_after_failure = 15, failure_memory = 100,
      max_iter_soft = 50;
  bool verbose = false, unconstrained_first = true;
};

struct DenseQPImpl;

class DenseQP {
 public:
  // primal_dual: ProxQP's PrimalDualLDLT backend (else its automatic choice)
  DenseQP(int n, int n_in, const QPConf& conf, bool primal_dual = false);
  ~DenseQP();
  DenseQP(const DenseQP&) = delete;
  DenseQP& operator=(const DenseQP&) = delete;

  // H (n x n), C (n_in x n) row-major; g, lb, ub, warm (n); l, u (n_in). Returns whether
  // ProxQP reported SOLVED with a finite x; `iters` gets its iteration count.
  bool run(const double* H, const double* g, const double* C, const double* l, const double* u,
           const double* lb, const double* ub, const double* warm, int* iters);
  const double* x() const;  // the last solution (valid until the next run)
  void set_max_iter(int k);  // ProxQP's iteration limit for the next runs
  int n() const { return n_; }
  int n_in() const { return n_in_; }
  bool initialised() const { return initialised_; }
  double last_ns = 0.0;  // wall time of the last init/update + solve [ns]

 private:
  int n_, n_in_;
  bool initialised_ = false;
  std::unique_ptr<DenseQPImpl> impl_;
};

}  // namespace hp
