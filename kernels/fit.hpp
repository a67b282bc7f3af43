// Nonlinear least squares for the cooling law E(t) = E_s / (1 + (t - t_s)/t_c)^beta over a window [t_s, t_e].
#pragma once
#include <cmath>
#include <vector>

namespace granular {

struct CoolingFit {
  bool ok = false;
  double beta = 0, beta_stderr = 0;
  double t_c = 0, t_c_stderr = 0;
  double E_s = 0;           // fitted energy at t_s
  double t_lo = 0, t_hi = 0;  // window actually used
  int points = 0;
  double rms_log_residual = 0;
};

// Fits ln E = ln E_s - beta ln(1 + (t - t_s)/t_c) (Levenberg-Marquardt, t_c kept positive through ln t_c) to the
// samples with t_lo <= t <= t_hi, t_s = t_lo. Standard errors from the residual variance times (J^T J)^-1.
// Needs at least 5 points with positive E; returns ok = false otherwise.
// With fixed_beta finite, beta is held at that value and only E_s and t_c are fitted (Haff's law: beta = 2).
// With fixed_E_s finite (> 0), E_s is held at that value (the paper's Eq. (1) from t = 0 with E(0) measured).
CoolingFit fit_cooling(const std::vector<double>& t, const std::vector<double>& E, double t_lo, double t_hi,
                       double fixed_beta = NAN, double fixed_E_s = NAN);

}  // namespace granular
