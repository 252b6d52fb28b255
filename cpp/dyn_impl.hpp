// Private to the Pinocchio translation units.
#pragma once
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

#include "dynamics.hpp"

namespace hp {

pinocchio::Model* model_from_python(PyObject* pin_model);  // pin_bridge.cpp

struct DynImpl {
  pinocchio::Model* model;
  pinocchio::Data data;
  explicit DynImpl(pinocchio::Model* m) : model(m), data(*m) {}
};

}  // namespace hp
