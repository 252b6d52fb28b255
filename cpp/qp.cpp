#include "qp.hpp"

#include <chrono>
#include <cmath>
#include <proxsuite/proxqp/dense/dense.hpp>

namespace hp {

namespace pq = proxsuite::proxqp;
using RowMatX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using CMat = Eigen::Map<const RowMatX>;
using CVec = Eigen::Map<const Eigen::VectorXd>;

struct DenseQPImpl {
  pq::dense::QP<double> qp;
  DenseQPImpl(int n, int n_in, bool primal_dual)
      : qp(n, 0, n_in, true, pq::HessianType::Dense,
           primal_dual ? pq::DenseBackend::PrimalDualLDLT : pq::DenseBackend::Automatic) {}
};

DenseQP::DenseQP(int n, int n_in, const QPConf& c, bool primal_dual)
    : n_(n), n_in_(n_in), impl_(std::make_unique<DenseQPImpl>(n, n_in, primal_dual)) {
  // condensed_qp._configure
  auto& st = impl_->qp.settings;
  st.eps_abs = c.eps_abs;
  st.eps_rel = c.eps_rel;
  st.max_iter = c.max_iter;
  st.verbose = c.verbose;
  st.max_iter_in = c.max_iter_in;
  st.eps_primal_inf = c.eps_infeasible;
  st.eps_dual_inf = c.eps_infeasible;
  st.initial_guess = pq::InitialGuessStatus::WARM_START;
}

DenseQP::~DenseQP() = default;

void DenseQP::set_max_iter(int k) { impl_->qp.settings.max_iter = k; }

bool DenseQP::run(const double* H, const double* g, const double* C, const double* l,
                  const double* u, const double* lb, const double* ub, const double* warm,
                  int* iters) {
  auto& qp = impl_->qp;
  const int n = n_, m = n_in_;
  auto t0 = std::chrono::steady_clock::now();
  if (!initialised_) {
    qp.init(CMat(H, n, n), CVec(g, n), proxsuite::nullopt, proxsuite::nullopt, CMat(C, m, n), CVec(l, m),
            CVec(u, m), CVec(lb, n), CVec(ub, n));
    initialised_ = true;
  } else {
    qp.update(CMat(H, n, n), CVec(g, n), proxsuite::nullopt, proxsuite::nullopt, CMat(C, m, n), CVec(l, m),
              CVec(u, m), CVec(lb, n), CVec(ub, n));
  }
  qp.solve(CVec(warm, n), proxsuite::nullopt, proxsuite::nullopt);
  last_ns = std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0).count();
  *iters = static_cast<int>(qp.results.info.iter);
  if (qp.results.info.status != pq::QPSolverOutput::PROXQP_SOLVED) return false;
  return qp.results.x.allFinite();
}

const double* DenseQP::x() const { return impl_->qp.results.x.data(); }

}  // namespace hp
