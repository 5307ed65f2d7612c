#include <string.h>
#define CHUNK 128
/* The direct method's Hessians in the free control points, in upper band storage, from the
   per-point Hessians of the running cost (DirectNewton._derivatives_many; its NumPy assembly
   is the reference, test_banded.py).

   starts iterates, I knot intervals of Q quadrature points each, S = degree + 1 control points
   per interval (interval I's are I .. I + S - 1; the free ones are 2 .. K - 3, numbered from
   0: Kf of them), n joints.
     phi  (I, S, S, Q, 3, 3): w_i T s_a s_b Bs_i[a, k] Bs_i[b, m] (DirectNewton._scaled);
     h    (starts, I, Q, 3n, 3n), each point's Hessian column-major: h[(b n + l) 3n + a n + j]
          is d2L / d(a, j) d(b, l) (a, b: q, q', q''; j, l: joints);
     band (starts, bw + 1, Kf n), zeroed: entry (bw + r - c) Kf n + c is H[r][c], r <= c;
     work (9 Q + S) starts n n doubles, rb starts Kf n (bw + 1).
   Entry (k, j; m, l) of interval I's block is sum_(i, a, b) phi[I, k, m, i, a, b]
   h[., I, i][(a, j), (b, l)]: per interval, the points' Hessians of every start are laid out
   as a (9Q) x (starts n n) matrix (rows (i, a, b), columns (start, j, l)) and each block
   k <= m needed is one row of phi times it (the inner loop runs along the columns: vector
   code, as long as NumPy's product with the starts side by side); of the diagonal
   blocks only j <= l is kept, the blocks k > m are the lower triangle. The same products and
   sums as NumPy's, which computes every block. */
void band_hessians(long starts, long I, long Q, long S, long n, long Kf, long bw,
                   const double* restrict phi, const double* restrict h,
                   double* restrict band, double* restrict work, double* restrict rb) {
  const long n3 = 3 * n, nn = n * n, h_size = 9 * nn, m = Kf * n, rows = 9 * Q;
  const long cols = starts * nn;                 /* (start, j, l), every start side by side */
  double* restrict hr = work;
  double* restrict out = work + rows * cols;
  long s, iv, i, a, b, k, mm, l, j, t, x;
  memset(rb, 0, sizeof(double) * starts * m * (bw + 1));
  for (iv = 0; iv < I; ++iv) {
    const double* ph = phi + iv * S * S * rows;
    for (s = 0; s < starts; ++s)
      for (i = 0; i < Q; ++i) {
        const double* hp = h + ((s * I + iv) * Q + i) * h_size;
        for (a = 0; a < 3; ++a)
          for (b = 0; b < 3; ++b) {
            /* h[(b n + l) 3n + a n + j] = h[(a n + j) 3n + b n + l]: the Hessian is
               symmetric (to the bit: one expression per entry pair) */
            double* row = hr + (i * 9 + a * 3 + b) * cols + s * nn;
            for (j = 0; j < n; ++j)
              memcpy(row + j * n, hp + (a * n + j) * n3 + b * n, sizeof(double) * n);
          }
      }
    for (k = 0; k < S; ++k) {
      const long ck = iv + k - 2;
      long first = k, last = S, x0, x1;        /* the blocks (k, first .. last - 1) needed */
      if (ck < 0 || ck >= Kf) continue;
      while (last > first && iv + last - 1 - 2 >= Kf) --last;
      memset(out, 0, sizeof(double) * (last - first) * cols);
      /* Columns in chunks that stay in the first-level cache while every block of row k
         takes its share of them: each point's Hessian entry is read once per k, not once per
         block (the product was bound by the reads). */
      for (x0 = 0; x0 < cols; x0 += CHUNK) {
        x1 = x0 + CHUNK < cols ? x0 + CHUNK : cols;
        for (t = 0; t < rows; ++t) {
          const double* src = hr + t * cols;
          for (mm = first; mm < last; ++mm) {
            const double pt = ph[(k * S + mm) * rows + t];
            double* o = out + (mm - first) * cols;
            for (x = x0; x < x1; ++x) o[x] += pt * src[x];
          }
        }
      }
      for (mm = first; mm < last; ++mm) {
        const long cm = iv + mm - 2;
        for (s = 0; s < starts; ++s) {
          /* by rows first (rb[r][c - r]: a block's row is contiguous there), into the band
             storage's columns at the end */
          double* rs = rb + s * m * (bw + 1);
          const double* o = out + (mm - first) * cols + s * nn;
          for (j = 0; j < n; ++j) {
            const long r = ck * n + j;
            double* dst = rs + r * (bw + 1) + cm * n - r;
            for (l = (mm == k ? j : 0); l < n; ++l) dst[l] += o[j * n + l];
          }
        }
      }
    }
  }
  for (s = 0; s < starts; ++s) {
    double* bs = band + s * (bw + 1) * m;
    const double* rs = rb + s * m * (bw + 1);
    long r, d;
    for (r = 0; r < m; ++r)
      for (d = 0; d <= bw && r + d < m; ++d) bs[(bw - d) * m + r + d] = rs[r * (bw + 1) + d];
  }
}
