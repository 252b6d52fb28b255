// The C++ pinocchio::Model inside a Python pin.Model, by boost.python's lvalue converter.
// This works because the extension links the same libboost_python of the pin wheel (one
// converter registry) and is compiled against the same Pinocchio headers; `pinocchio` must be
// imported first (aprmpc imports it before aprmpc._hotpath).
#include <boost/python.hpp>
#include <stdexcept>

#include "dyn_impl.hpp"

namespace hp {

pinocchio::Model* model_from_python(PyObject* pin_model) {
  namespace bp = boost::python;
  bp::object obj{bp::handle<>(bp::borrowed(pin_model))};
  bp::extract<pinocchio::Model&> ex(obj);
  if (!ex.check())
    throw std::invalid_argument("not a pinocchio.Model (boost.python extract failed)");
  return &ex();
}

}  // namespace hp
