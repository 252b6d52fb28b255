// computeJointTorqueRegressor is not among libpinocchio's explicit instantiations: it is
// compiled here (its own translation unit: the heaviest one to compile).
#include <pinocchio/algorithm/regressor.hpp>

#include "dyn_impl.hpp"

namespace hp {

void Dynamics::regressor(const double* q, const double* v, const double* a, double* Y) {
  const int n = impl_->model->nv;
  using CVecMap = Eigen::Map<const Eigen::VectorXd>;
  using RowMatX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  const auto& R = pinocchio::computeJointTorqueRegressor(*impl_->model, impl_->data,
                                                         CVecMap(q, n), CVecMap(v, n),
                                                         CVecMap(a, n));
  Eigen::Map<RowMatX>(Y, n, R.cols()) = R;
}

}  // namespace hp
