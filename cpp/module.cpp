// aprmpc._hotpath: the nanobind module.
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>
#include <pinocchio/config.hpp>
#include <proxsuite/config.hpp>

#include "hotpath.hpp"
#include "observer.hpp"
#include "plant.hpp"

namespace hp {
namespace {

int hp_traverse(PyObject* self, visitproc visit, void* arg) {
  Py_VISIT(Py_TYPE(self));
  if (!nb::inst_ready(self)) return 0;
  return nb::inst_ptr<Hotpath>(self)->traverse(visit, arg);
}

int hp_clear(PyObject* self) {
  if (nb::inst_ready(self)) nb::inst_ptr<Hotpath>(self)->clear();
  return 0;
}

PyType_Slot hp_slots[] = {{Py_tp_traverse, reinterpret_cast<void*>(hp_traverse)},
                          {Py_tp_clear, reinterpret_cast<void*>(hp_clear)},
                          {0, nullptr}};

using CArr = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using OutArr = nb::ndarray<nb::numpy, double>;

// a numpy copy of an Eigen matrix / vector
OutArr to_numpy(const RowMat& m, bool as_vector = false) {
  double* buf = new double[m.size()];
  std::copy(m.data(), m.data() + m.size(), buf);
  nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  if (as_vector) {
    size_t shape[1] = {static_cast<size_t>(m.size())};
    return OutArr(buf, 1, shape, owner);
  }
  size_t shape[2] = {static_cast<size_t>(m.rows()), static_cast<size_t>(m.cols())};
  return OutArr(buf, 2, shape, owner);
}
OutArr vec_numpy(const Vec& v) { return to_numpy(RowMat(v.transpose()), true); }

RowMat as_mat(const CArr& a, long rows, long cols) {
  if (static_cast<long>(a.size()) != rows * cols) throw std::invalid_argument("wrong shape");
  return CMapM(a.data(), rows, cols);
}

// the ZOH of one linearisation (unit tests against aprmpc.model.discretize)
nb::tuple zoh(CArr Aq, CArr Av, CArr Minv, CArr c, double Ts) {
  const long n = static_cast<long>(Aq.shape(0));
  Zoh z(static_cast<int>(n), Ts);
  RowMat A(2 * n, 2 * n), B(2 * n, n);
  Vec d(2 * n);
  z(as_mat(Aq, n, n), as_mat(Av, n, n), as_mat(Minv, n, n), CMapV(c.data(), 2 * n), A.data(),
    B.data(), d.data());
  return nb::make_tuple(to_numpy(A), to_numpy(B), vec_numpy(d));
}

// the condensing of Np stages (unit tests against CondensedQP.condense)
nb::dict condense(CArr A, CArr B, CArr D, CArr e0, CArr Qstack, CArr R, nb::object V2_inv,
                  nb::object brake_c) {
  const long Np = static_cast<long>(A.shape(0)), nx = static_cast<long>(A.shape(1));
  const long n = nx / 2;
  CondenseSpec s;
  s.n = static_cast<int>(n);
  s.nx = static_cast<int>(nx);
  s.Np = static_cast<int>(Np);
  s.braking = !brake_c.is_none();
  s.nr = static_cast<int>(s.braking ? nx + n : nx);
  if (s.braking) s.brake_c = CMapV(nb::cast<CArr>(brake_c).data(), n);
  RowMat Qs = as_mat(Qstack, Np * nx, nx);
  for (long i = 0; i < Np; ++i) s.Qs.push_back(Qs.block(i * nx, 0, nx, nx));
  s.Rs = as_mat(R, n, n);
  s.terminal = !V2_inv.is_none();
  if (s.terminal) {
    RowMat k = as_mat(nb::cast<CArr>(V2_inv), 2, 2);
    s.Vinv = Kron2{k(0, 0), k(0, 1), k(1, 0), k(1, 1)};
  }
  Condenser c(s);
  c.condense(A.data(), B.data(), D.data(), e0.data());
  nb::dict out;
  const long m = Np * s.nr;
  out["H"] = to_numpy(c.H);
  out["g"] = vec_numpy(c.g);
  out["C_rows"] = to_numpy(RowMat(c.C.topRows(m)));
  out["C_term"] = to_numpy(RowMat(c.C.bottomRows(nx)));
  out["E_free"] = to_numpy(c.E);
  out["E_rows"] = to_numpy(c.Erows);
  RowMat G(Np * nx, Np * n);
  for (long i = 0; i < Np; ++i) G.block(i * nx, 0, nx, Np * n) = c.C.block(i * s.nr, 0, nx, Np * n);
  out["G"] = to_numpy(G);
  return out;
}

Vec as_vec(const CArr& a, long n, const char* name) {
  if (static_cast<long>(a.size()) != n)
    throw std::invalid_argument(std::string(name) + ": wrong size");
  return CMapV(a.data(), n);
}

// PlantRK4's spec from the Python plant's arrays
PlantSpec plant_spec(CArr viscous, CArr coulomb, double eps, CArr amp,
                     CArr freq, CArr phase, CArr lag_mask, CArr lag_safe, CArr elastic, CArr K,
                     CArr D, CArr Jm_safe) {
  const long n = static_cast<long>(viscous.size());
  PlantSpec s;
  s.viscous = as_vec(viscous, n, "viscous");
  s.coulomb = as_vec(coulomb, n, "coulomb");
  s.coulomb_eps = eps;
  const long K_ = amp.ndim() == 2 ? static_cast<long>(amp.shape(1)) : 0;
  s.amp = as_mat(amp, K_ ? n : 0, K_);
  s.freq = as_mat(freq, K_ ? n : 0, K_);
  s.phase = as_mat(phase, K_ ? n : 0, K_);
  s.lag_mask = as_vec(lag_mask, n, "lag_mask");
  s.lag_safe = as_vec(lag_safe, n, "lag_safe");
  s.elastic = as_vec(elastic, n, "elastic");
  s.K = as_vec(K, n, "K");
  s.D = as_vec(D, n, "D");
  s.Jm_safe = as_vec(Jm_safe, n, "Jm_safe");
  return s;
}

using MArr = nb::ndarray<double, nb::c_contig, nb::device::cpu>;

// RowKernel over a Python ModelTable's arrays: ModelTable._compute's row math from C++
class TableRows {
 public:
  TableRows(nb::handle model, int n, double Ts, CArr Av_target, CArr A_bar, CArr V2, CArr V2_inv,
            CArr a_bar, std::vector<int> cols, std::vector<int> joints)
      : model_(nb::borrow(model)), dyn_(model.ptr()) {
    RowSpec rs;
    rs.n = n;
    rs.Ts = Ts;
    rs.Av_target = as_mat(Av_target, n, 2 * n);
    rs.A_bar = as_mat(A_bar, 2 * n, 2 * n);
    RowMat v = as_mat(V2, 2, 2), vi = as_mat(V2_inv, 2, 2);
    rs.V = Kron2{v(0, 0), v(0, 1), v(1, 0), v(1, 1)};
    rs.Vinv = Kron2{vi(0, 0), vi(0, 1), vi(1, 0), vi(1, 1)};
    rs.a_bar = as_vec(a_bar, n, "a_bar");
    rs.table_cols = std::move(cols);
    rs.table_joints = std::move(joints);
    k_ = std::make_unique<RowKernel>(&dyn_, std::move(rs));
    n_ = n;
  }
  // row r (buffer index) of `table`, in place
  void compute(nb::handle table, long r) {
    const long n = n_, nx = 2 * n, pc = k_->pc();
    auto get = [&](const char* name, long per_row) {
      MArr a = nb::cast<MArr>(table.attr(name));
      if (r < 0 || static_cast<long>(a.size()) < (r + 1) * per_row)
        throw std::out_of_range(std::string("ModelTable.") + name + ": row outside the buffer");
      return a.data() + r * per_row;
    };
    const double* xr = get("xr", nx);
    const double* acc = get("acc", n);
    if (static_cast<long>(nb::cast<MArr>(table.attr("xr")).size()) < (r + 2) * nx)
      throw std::out_of_range("ModelTable.xr: the next reference sample is outside the buffer");
    RowOut o{get("u", n),        get("tau_rest", n), pc ? get("Y", n * pc) : nullptr,
             get("A", nx * nx),  get("B", nx * n),   get("D", nx),
             get("K", n * nx),   get("v_term", n),   get("D_res", nx),
             get("delta_A", nx * nx), get("delta_B", nx), get("a_eff", n),
             get("Minv", n * n)};
    k_->compute(xr, acc, o);
  }

 private:
  nb::object model_;
  Dynamics dyn_;
  std::unique_ptr<RowKernel> k_;
  long n_ = 0;
};

void plant_rigid(PlantRK4& p, double t, MArr q, MArr v, CArr tau, double length, int steps) {
  const size_t n = static_cast<size_t>(p.nv());
  if (q.size() != n || v.size() != n || tau.size() != n)
    throw std::invalid_argument("q, v, tau: wrong size");
  p.rigid(t, q.data(), v.data(), tau.data(), length, steps);
}

void plant_aug(PlantRK4& p, double t, MArr y, CArr tau_cmd, nb::object factor, CArr ext,
               double length, int steps, MArr delivered) {
  const size_t n = static_cast<size_t>(p.nv());
  if (y.size() != 5 * n || tau_cmd.size() != n || ext.size() != n || delivered.size() != n)
    throw std::invalid_argument("y, tau_cmd, ext, delivered: wrong size");
  const double* fac = nullptr;
  CArr fa;
  if (!factor.is_none()) {
    fa = nb::cast<CArr>(factor);
    if (fa.size() != n) throw std::invalid_argument("factor: wrong size");
    fac = fa.data();
  }
  p.aug(t, y.data(), tau_cmd.data(), fac, ext.data(), length, steps, delivered.data());
}

nb::list take_calls(Hotpath& h) {
  nb::list out;
  for (const QPCall& c : h.calls) {
    nb::dict d;
    d["which"] = c.which;
    d["init"] = c.init;
    d["H"] = to_numpy(c.H);
    d["C"] = to_numpy(c.C);
    d["g"] = vec_numpy(c.g);
    d["l"] = vec_numpy(c.l);
    d["u"] = vec_numpy(c.u);
    d["lb"] = vec_numpy(c.lb);
    d["ub"] = vec_numpy(c.ub);
    d["warm"] = vec_numpy(c.warm);
    out.append(d);
  }
  h.calls.clear();
  return out;
}

}  // namespace
}  // namespace hp

NB_MODULE(_hotpath, m) {
  using namespace hp;
  m.doc() = "aprmpc's compiled hot path: RobustAdaptiveMPC's control step in one C++ call";
  m.attr("PIN_VERSION") = PINOCCHIO_VERSION;
  m.attr("PROXSUITE_VERSION") = PROXSUITE_VERSION;
  m.attr("EIGEN_VERSION") = std::to_string(EIGEN_WORLD_VERSION) + "." +
                            std::to_string(EIGEN_MAJOR_VERSION) + "." +
                            std::to_string(EIGEN_MINOR_VERSION);
  m.attr("SIMD") = std::string(Eigen::SimdInstructionSetsInUse());
  m.def("zoh", &zoh, nb::arg("Aq"), nb::arg("Av"), nb::arg("Minv"), nb::arg("c"), nb::arg("Ts"));
  m.def("condense", &condense, nb::arg("A"), nb::arg("B"), nb::arg("D"), nb::arg("e0"),
        nb::arg("Qstack"), nb::arg("R"), nb::arg("V2_inv").none(), nb::arg("brake_c").none());
  nb::class_<TableRows>(m, "TableRows")
      .def(nb::init<nb::handle, int, double, CArr, CArr, CArr, CArr, CArr, std::vector<int>,
                    std::vector<int>>(),
           nb::arg("model"), nb::arg("n"), nb::arg("Ts"), nb::arg("Av_target"), nb::arg("A_bar"),
           nb::arg("V2"), nb::arg("V2_inv"), nb::arg("a_bar"), nb::arg("cols"),
           nb::arg("joints"))
      .def("compute", &TableRows::compute, nb::arg("table"), nb::arg("r"));
  nb::class_<PlantRK4>(m, "PlantRK4")
      .def("__init__",
           [](PlantRK4* self, nb::handle model, CArr viscous, CArr coulomb, double eps, CArr amp,
              CArr freq, CArr phase, CArr lag_mask, CArr lag_safe, CArr elastic, CArr K, CArr D,
              CArr Jm_safe) {
             new (self) PlantRK4(model.ptr(), plant_spec(viscous, coulomb, eps, amp, freq, phase,
                                                         lag_mask, lag_safe, elastic, K, D,
                                                         Jm_safe));
           },
           nb::arg("model"), nb::arg("viscous"), nb::arg("coulomb"), nb::arg("coulomb_eps"),
           nb::arg("amplitude"), nb::arg("frequency"), nb::arg("phase"), nb::arg("lag_mask"),
           nb::arg("lag_safe"), nb::arg("elastic"), nb::arg("K"), nb::arg("D"),
           nb::arg("Jm_safe"))
      .def("rigid", &plant_rigid, nb::arg("t"), nb::arg("q"), nb::arg("v"), nb::arg("tau"),
           nb::arg("length"), nb::arg("steps"))
      .def("aug", &plant_aug, nb::arg("t"), nb::arg("y"), nb::arg("tau_cmd"),
           nb::arg("factor").none(), nb::arg("ext"), nb::arg("length"), nb::arg("steps"),
           nb::arg("delivered"));
  using LongArr = nb::ndarray<long, nb::c_contig, nb::device::cpu>;
  using BoolArr = nb::ndarray<const bool, nb::c_contig, nb::device::cpu>;
  nb::class_<ObserverCore>(m, "ObserverCore")
      .def("__init__",
           [](ObserverCore* self, nb::handle model, int n, int G, double Ts, int substeps,
              double forget, CArr L, CArr Sinv) {
             if (n < 1 || G < 1 || L.size() != 4 * static_cast<size_t>(n) * (G + 1) ||
                 Sinv.size() != 3 * static_cast<size_t>(n) * G)
               throw std::invalid_argument("ObserverCore: L must hold 4 n (G + 1), Sinv 3 n G");
             new (self) ObserverCore(model.ptr(), n, G, Ts, substeps, forget, L.data(),
                                     Sinv.data());
           },
           nb::arg("model"), nb::arg("n"), nb::arg("G"), nb::arg("Ts"), nb::arg("substeps"),
           nb::arg("forget"), nb::arg("L"), nb::arg("Sinv"))
      .def("update",
           [](ObserverCore& o, MArr x, CArr y, CArr tau, MArr N, LongArr idx,
              std::optional<BoolArr> skip) {
             const size_t n = tau.size();
             if (x.size() != 2 * n || y.size() != 2 * n || N.size() != 3 * n ||
                 idx.size() != n || (skip && skip->size() != n))
               throw std::invalid_argument("ObserverCore.update: x, y (2n), tau (n), N (3n), "
                                           "idx (n), skip (n or None) expected");
             o.update(x.data(), y.data(), tau.data(), N.data(), idx.data(),
                      skip ? skip->data() : nullptr);
           },
           nb::arg("x"), nb::arg("y"), nb::arg("tau"), nb::arg("N"), nb::arg("idx"),
           nb::arg("skip").none() = nb::none());
  nb::class_<Hotpath>(m, "Hotpath", nb::type_slots(hp_slots))
      .def(nb::init<nb::dict>(), nb::arg("spec"))
      .def("step", &Hotpath::step, nb::arg("t"), nb::arg("x"))
      .def("core", &Hotpath::core, nb::arg("t"), nb::arg("x"))
      .def("prepare", &Hotpath::prepare)
      .def("ensure", &Hotpath::ensure, nb::arg("k"))
      .def("compute_row", &Hotpath::compute_row_py, nb::arg("m"))
      .def("estimator_update", &Hotpath::estimator_update, nb::arg("x0"), nb::arg("x1"),
           nb::arg("tau"))
      .def("views", &Hotpath::views)
      .def("bench", &Hotpath::bench, nb::arg("what"), nb::arg("reps") = 200)
      .def("take_calls", &take_calls)
      .def_rw("capture", &Hotpath::capture)
      .def_ro("solver_ns", &Hotpath::solver_ns)
      .def_ro("prepared_steps", &Hotpath::prepared_steps);
}
