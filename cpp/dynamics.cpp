#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <stdexcept>

#include "dyn_impl.hpp"

namespace hp {

using CVecMap = Eigen::Map<const Eigen::VectorXd>;
using RowMatX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

Dynamics::Dynamics(PyObject* pin_model)
    : impl_(std::make_unique<DynImpl>(model_from_python(pin_model))) {
  if (impl_->model->nq != impl_->model->nv)
    throw std::invalid_argument("the hot path needs nq == nv");
}

Dynamics::~Dynamics() = default;

int Dynamics::nv() const { return impl_->model->nv; }
int Dynamics::nbodies() const { return impl_->model->njoints - 1; }

void Dynamics::rnea(const double* q, const double* v, const double* a, double* tau) {
  const int n = impl_->model->nv;
  pinocchio::rnea(*impl_->model, impl_->data, CVecMap(q, n), CVecMap(v, n), CVecMap(a, n));
  Eigen::Map<Eigen::VectorXd>(tau, n) = impl_->data.tau;
}

void Dynamics::aba(const double* q, const double* v, const double* tau, double* a) {
  const int n = impl_->model->nv;
  pinocchio::aba(*impl_->model, impl_->data, CVecMap(q, n), CVecMap(v, n), CVecMap(tau, n));
  Eigen::Map<Eigen::VectorXd>(a, n) = impl_->data.ddq;
}

void Dynamics::aba_derivatives(const double* q, const double* v, const double* tau,
                               double* ddq_dq, double* ddq_dv, double* Minv) {
  const int n = impl_->model->nv;
  auto& d = impl_->data;
  pinocchio::computeABADerivatives(*impl_->model, d, CVecMap(q, n), CVecMap(v, n),
                                   CVecMap(tau, n));
  d.Minv.triangularView<Eigen::StrictlyLower>() =
      d.Minv.transpose().triangularView<Eigen::StrictlyLower>();
  Eigen::Map<RowMatX>(ddq_dq, n, n) = d.ddq_dq;
  Eigen::Map<RowMatX>(ddq_dv, n, n) = d.ddq_dv;
  Eigen::Map<RowMatX>(Minv, n, n) = d.Minv;
}

void Dynamics::get_parameters(int joint, double* pi) const {
  Eigen::Map<Eigen::Matrix<double, 10, 1>> out(pi);
  out = impl_->model->inertias.at(joint).toDynamicParameters();
}

void Dynamics::set_parameters(int joint, const double* pi) {
  impl_->model->inertias.at(joint) =
      pinocchio::Inertia::FromDynamicParameters(Eigen::Map<const Eigen::Matrix<double, 10, 1>>(pi));
}

}  // namespace hp
