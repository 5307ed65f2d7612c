#include <math.h>

/* The clearances' barrier, assembled term by term (riemannian_planner.clearance.
 * ClearanceBarrier): for each term k within the barrier's reach, at point p[k], of sphere
 * a[k] (and, for a self-collision term, sphere b[k] >= 0), with the margin's gradient ga, gb
 * in the spheres' centres and the barrier's first and second derivatives d1, d2:
 *
 *     Jq = ga^T Jc[p, a] + gb^T Jc[p, b]          (the margin's gradient in q)
 *     grad[p] += d1 Jq,   H[p] += d2 Jq Jq^T,   GC[p, a] += d1 ga,   GC[p, b] += d1 gb.
 *
 * Jc is the centres' Jacobian as the kinematics function's map returns it: row 3 s + c of
 * sphere s, coordinate c, at point P and joint j is Jc[(3 s + c) * row + P * n + j]. */
void clearance_assemble(long K, long n, long spheres, long row, const long *p, const long *a,
                        const long *b, const double *ga, const double *gb, const double *d1,
                        const double *d2, const double *Jc, double *grad, double *H,
                        double *GC)
{
    double jq[n];
    for (long k = 0; k < K; ++k) {
        const long P = p[k], A = a[k], B = b[k];
        const double *g = ga + 3 * k;
        const double *ja = Jc + 3 * A * row + P * n;
        for (long j = 0; j < n; ++j)
            jq[j] = g[0] * ja[j] + g[1] * ja[row + j] + g[2] * ja[2 * row + j];
        double *gc = GC + P * 3 * spheres;
        const double w1 = d1[k], w2 = d2[k];
        gc[3 * A] += w1 * g[0];
        gc[3 * A + 1] += w1 * g[1];
        gc[3 * A + 2] += w1 * g[2];
        if (B >= 0) {
            const double *h = gb + 3 * k;
            const double *jb = Jc + 3 * B * row + P * n;
            for (long j = 0; j < n; ++j)
                jq[j] += h[0] * jb[j] + h[1] * jb[row + j] + h[2] * jb[2 * row + j];
            gc[3 * B] += w1 * h[0];
            gc[3 * B + 1] += w1 * h[1];
            gc[3 * B + 2] += w1 * h[2];
        }
        double *gr = grad + P * n;
        double *hp = H + P * n * n;
        for (long i = 0; i < n; ++i) {
            gr[i] += w1 * jq[i];
            const double wi = w2 * jq[i];
            for (long j = 0; j < n; ++j)
                hp[i * n + j] += wi * jq[j];
        }
    }
}

/* The screen (riemannian_planner.clearance.ClearanceBarrier._screen): at point P, term t's
 * relative margin's lower bound. An obstacle term (slot[t] >= 0, in use) takes the
 * L-infinity distance of its sphere's centre to the slot's box (centre, half sizes:
 * boxes[6 slot ...]), less the sphere's radius and the margin; a term of an empty slot FAR;
 * a self-collision term (slot[t] < 0) the smoothed distance of its two spheres' centres less
 * both radii and the margin. C holds the centres as the kinematics function returns them:
 * coordinate c of sphere s at point P is C[(3 s + c) * N + P]. Everything over `scale`. */
static inline double screen_term(long N, long P, long t, const long *a, const long *b,
                                 const long *slot, const unsigned char *used,
                                 const double *radii, const double *boxes, double margin,
                                 double far, double scale, double smooth2, const double *C)
{
    const long A = a[t], k = slot[t];
    const double ca0 = C[3 * A * N + P], ca1 = C[(3 * A + 1) * N + P],
                 ca2 = C[(3 * A + 2) * N + P];
    if (k >= 0) {
        if (!used[k])
            return far;
        const double *box = boxes + 6 * k;
        double d = fabs(ca0 - box[0]) - box[3];
        const double d1 = fabs(ca1 - box[1]) - box[4];
        const double d2 = fabs(ca2 - box[2]) - box[5];
        /* (NaN propagates, as in NumPy's max) */
        if (d1 > d || isnan(d1)) d = d1;
        if (d2 > d || isnan(d2)) d = d2;
        return (d - radii[A] - margin) / scale;
    }
    const long B = b[t];
    const double e0 = ca0 - C[3 * B * N + P], e1 = ca1 - C[(3 * B + 1) * N + P],
                 e2 = ca2 - C[(3 * B + 2) * N + P];
    return (sqrt(e0 * e0 + e1 * e1 + e2 * e2 + smooth2) - radii[A] - radii[B] - margin)
        / scale;
}

/* The screen at N points: x[P * terms + t]. */
void clearance_screen(long N, long terms, const long *a, const long *b, const long *slot,
                      const unsigned char *used, const double *radii, const double *boxes,
                      double margin, double far, double scale, double smooth2,
                      const double *C, double *x)
{
    for (long P = 0; P < N; ++P)
        for (long t = 0; t < terms; ++t)
            x[P * terms + t] = screen_term(N, P, t, a, b, slot, used, radii, boxes, margin,
                                           far, scale, smooth2, C);
}

/* The screen's candidates: the (point, term) pairs whose bound less its shift (shift[t], or
 * per point shift[P * terms + t]) is below `reach`, in the order of the points then the
 * terms, into p, t and x (room for N * terms). Returns how many. */
long clearance_candidates(long N, long terms, const long *a, const long *b, const long *slot,
                          const unsigned char *used, const double *radii,
                          const double *boxes, double margin, double far, double scale,
                          double smooth2, const double *C, const double *shift,
                          long per_point, double reach, long *p, long *t, double *x)
{
    long K = 0;
    for (long P = 0; P < N; ++P) {
        const double *sh = per_point ? shift + P * terms : shift;
        for (long k = 0; k < terms; ++k) {
            const double v = screen_term(N, P, k, a, b, slot, used, radii, boxes, margin,
                                         far, scale, smooth2, C) - sh[k];
            if (v < reach) {
                p[K] = P;
                t[K] = k;
                x[K] = v;
                ++K;
            }
        }
    }
    return K;
}
