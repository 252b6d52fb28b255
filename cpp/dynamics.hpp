// Pinocchio on the C++ side, behind an opaque handle (only dynamics.cpp, regressor.cpp and
// pin_bridge.cpp include Pinocchio's headers).
#pragma once
#include <memory>

struct _object;
typedef _object PyObject;

namespace hp {

struct DynImpl;

// The pinocchio::Model held by a Python pin.Model (borrowed: the Python object must stay
// alive, and edits to its inertias from Python or from here are seen by both) with a
// pinocchio::Data of its own. All matrices are row-major.
class Dynamics {
 public:
  explicit Dynamics(PyObject* pin_model);
  ~Dynamics();
  Dynamics(const Dynamics&) = delete;
  Dynamics& operator=(const Dynamics&) = delete;

  int nv() const;
  int nbodies() const;  // njoints - 1
  // a = ABA(q, v, tau)   (nv): the forward dynamics
  void aba(const double* q, const double* v, const double* tau, double* a);
  // tau = RNEA(q, v, a)   (nv)
  void rnea(const double* q, const double* v, const double* a, double* tau);
  // Y = computeJointTorqueRegressor(q, v, a)   (nv x 10 nbodies)
  void regressor(const double* q, const double* v, const double* a, double* Y);
  // computeABADerivatives(q, v, tau): ddq_dq, ddq_dv (nv x nv) and Minv made symmetric
  // (upper triangle copied down, as pinocchio's Python binding returns it)
  void aba_derivatives(const double* q, const double* v, const double* tau, double* ddq_dq,
                       double* ddq_dv, double* Minv);
  // the 10 dynamic parameters of body `joint` (1-based), and setting them
  // (Inertia::FromDynamicParameters, as aprmpc.model.inertial.set_body_parameters)
  void get_parameters(int joint, double* pi) const;
  void set_parameters(int joint, const double* pi);

 private:
  std::unique_ptr<DynImpl> impl_;
};

}  // namespace hp
