// The state observer's step (aprmpc.control.observer.StateObserver.update, the reference):
// the same arithmetic in one call — one RK4 step of ABA, the running mean of the
// innovations' outer products, the table entry consistent with it, the correction.
#pragma once
#include <vector>

#include "common.hpp"
#include "plant.hpp"

namespace hp {

class ObserverCore {
 public:
  // L: 4 x (n (G + 1)) row-major, the gains' qq, qv, vq, vv entries per joint and table
  // entry (entry G: the pass-through I); Sinv: n x G x 3, S⁻¹'s qq, 2 qv, vv entries
  ObserverCore(PyObject* pin_model, int n, int G, double Ts, int substeps, double forget,
               const double* L, const double* Sinv);
  // x (2n): the estimate, advanced one sample under tau (n) and corrected by y (2n), in
  // place; N (3n): the running mean, updated; idx (n): the table entry used (G: passed);
  // skip (n, or null): joints predicted only (a stale measurement: no innovation, N kept)
  void update(double* x, const double* y, const double* tau, double* N, long* idx,
              const bool* skip);

 private:
  PlantRK4 rk_;
  int n_, G_, substeps_;
  double Ts_, forget_;
  std::vector<double> L_, Sinv_;
};

}  // namespace hp
