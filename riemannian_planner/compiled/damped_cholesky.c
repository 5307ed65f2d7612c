
#include <math.h>
#include <string.h>
/* For each system s: solve (A_s + lam_s shift_s I) d_s = -g_s by Cholesky A = U'U of the
   upper band storage ab_s[(bw + r - c) * m + c] = A[r][c]; while that fails, lam_s *= 10,
   up to lam_max. ok_s: 1 solved, 0 gave up. work: (bw + 1) * m doubles. */
void damped_cholesky_steps(long S, long m, long bw, const double* ab, const double* shift,
                           double* lam, double lam_max, const double* g, double* d, int* ok,
                           double* u) {
  long s, j, c, k, r;
  for (s = 0; s < S; ++s) {
    const double* a = ab + s * (bw + 1) * m;
    const double* gs = g + s * m;
    double* x = d + s * m;
    ok[s] = 0;
    while (lam[s] < lam_max) {
      double add = lam[s] * shift[s];
      int good = 1;
      memcpy(u, a, sizeof(double) * (bw + 1) * m);
      for (j = 0; j < m; ++j) u[bw * m + j] += add;
#define U(row, col) u[(bw + (row) - (col)) * m + (col)]
      for (j = 0; j < m && good; ++j) {
        double ajj = U(j, j);
        for (k = j - bw > 0 ? j - bw : 0; k < j; ++k) ajj -= U(k, j) * U(k, j);
        if (!(ajj > 0.0)) { good = 0; break; }
        ajj = sqrt(ajj);
        U(j, j) = ajj;
        for (c = j + 1; c < m && c <= j + bw; ++c) {
          double t = U(j, c);
          for (k = c - bw > 0 ? c - bw : 0; k < j; ++k) t -= U(k, j) * U(k, c);
          U(j, c) = t / ajj;
        }
      }
      if (good) {
        for (r = 0; r < m; ++r) {           /* U' y = -g */
          double t = -gs[r];
          for (k = r - bw > 0 ? r - bw : 0; k < r; ++k) t -= U(k, r) * x[k];
          x[r] = t / U(r, r);
        }
        for (r = m - 1; r >= 0; --r) {      /* U x = y */
          double t = x[r];
          for (c = r + 1; c < m && c <= r + bw; ++c) t -= U(r, c) * x[c];
          x[r] = t / U(r, r);
        }
        for (r = 0; r < m; ++r) if (!isfinite(x[r])) { good = 0; break; }
      }
#undef U
      if (good) { ok[s] = 1; break; }
      lam[s] *= 10.0;
    }
  }
}
