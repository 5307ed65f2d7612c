#include <math.h>

/* One term's margin gradient in q, jq = ga^T Jc[P, A] (+ gb^T Jc[P, B] for a self-collision
 * term, B >= 0), with w1 (the barrier's slope) times its gradient in the centres added to
 * GC[P] (the layouts as clearance_assemble's below). */
static inline void term_gradient(long n, long row, long spheres, long P, long A, long B,
                                 const double *ga, const double *gb, double w1,
                                 const double *Jc, double *jq, double *GC)
{
    const double *ja = Jc + 3 * A * row + P * n;
    for (long j = 0; j < n; ++j)
        jq[j] = ga[0] * ja[j] + ga[1] * ja[row + j] + ga[2] * ja[2 * row + j];
    double *gc = GC + P * 3 * spheres;
    gc[3 * A] += w1 * ga[0];
    gc[3 * A + 1] += w1 * ga[1];
    gc[3 * A + 2] += w1 * ga[2];
    if (B >= 0) {
        const double *jb = Jc + 3 * B * row + P * n;
        for (long j = 0; j < n; ++j)
            jq[j] += gb[0] * jb[j] + gb[1] * jb[row + j] + gb[2] * jb[2 * row + j];
        gc[3 * B] += w1 * gb[0];
        gc[3 * B + 1] += w1 * gb[1];
        gc[3 * B + 2] += w1 * gb[2];
    }
}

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
        const long P = p[k];
        const double w1 = d1[k], w2 = d2[k];
        term_gradient(n, row, spheres, P, a[k], b[k], ga + 3 * k, gb + 3 * k, w1, Jc, jq, GC);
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

/* The smooth signed distance of the point p to a slot's shape (17 values: rotation,
 * column-major; centre; half sizes; rounding radius; cylinder flag) and, with g, its gradient
 * in p: riemannian_planner.clearance._signed_distance written out, its derivatives by hand
 * (the tests hold it to CasADi's). */
static double signed_distance(const double *p, const double *slot, double smooth, double far,
                              double *g)
{
    const double s2 = smooth * smooth, cyl = slot[16], box = 1.0 - cyl;
    const double *c = slot + 9, *h = slot + 12;
    const double e0 = p[0] - c[0], e1 = p[1] - c[1], e2 = p[2] - c[2];
    double x[3];
    for (int j = 0; j < 3; ++j)   /* x = R^T (p - c) */
        x[j] = slot[3 * j] * e0 + slot[3 * j + 1] * e1 + slot[3 * j + 2] * e2;
    const double radial = sqrt(x[0] * x[0] + x[1] * x[1] + s2);
    const double a0 = sqrt(x[0] * x[0] + s2), a1 = sqrt(x[1] * x[1] + s2),
                 a2 = sqrt(x[2] * x[2] + s2);
    const double d[3] = {box * (a0 - h[0]) + cyl * (radial - h[0]),
                         box * (a1 - h[1]) - cyl * far, a2 - h[2]};
    double r[3], q[3];
    for (int i = 0; i < 3; ++i) {
        q[i] = sqrt(d[i] * d[i] + s2);
        r[i] = 0.5 * (d[i] + q[i]);
    }
    const double S = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + s2);
    const double u = d[0] - d[1], su = sqrt(u * u + s2);
    const double m01 = 0.5 * (d[0] + d[1] + su);
    const double w = m01 - d[2], sw = sqrt(w * w + s2);
    const double m012 = 0.5 * (m01 + d[2] + sw);
    const double sn = sqrt(m012 * m012 + s2);
    const double inside = -0.5 * (-m012 + sn);
    if (g) {
        const double di = 0.5 * (1.0 - m012 / sn);              /* d inside / d m012 */
        const double dw = 0.5 * (1.0 + w / sw), d2w = 0.5 * (1.0 - w / sw);
        const double D0 = r[0] * 0.5 * (1.0 + d[0] / q[0]) / S + di * dw * 0.5 * (1.0 + u / su);
        const double D1 = r[1] * 0.5 * (1.0 + d[1] / q[1]) / S + di * dw * 0.5 * (1.0 - u / su);
        const double D2 = r[2] * 0.5 * (1.0 + d[2] / q[2]) / S + di * d2w;
        const double gx0 = D0 * (box * x[0] / a0 + cyl * x[0] / radial);
        const double gx1 = D0 * cyl * x[1] / radial + D1 * box * x[1] / a1;
        const double gx2 = D2 * x[2] / a2;
        for (int i = 0; i < 3; ++i)   /* R gx */
            g[i] = slot[i] * gx0 + slot[i + 3] * gx1 + slot[i + 6] * gx2;
    }
    return (S - smooth) + inside - slot[15] - 2.0 * smooth;
}

/* psi(x) = mu_b beta_delta(x) + rho sp(-x)^2 and its two derivatives
 * (riemannian_planner.clearance._barrier_terms). */
static void barrier_terms(double x, double mu_b, double delta, double rho, double width,
                          double *v)
{
    double b, b1, b2;
    if (x >= delta) {
        b = -log(x);
        b1 = -1.0 / x;
        b2 = 1.0 / (x * x);
    } else {
        const double z = (x - 2.0 * delta) / delta;
        b = 0.5 * (z * z - 1.0) - log(delta);
        b1 = (x - 2.0 * delta) / (delta * delta);
        b2 = 1.0 / (delta * delta);
    }
    const double w2 = width * width, r = sqrt(x * x + w2);
    const double sp = 0.5 * (r - x), sp1 = 0.5 * (x / r - 1.0), sp2 = 0.5 * w2 / (r * r * r);
    v[0] = mu_b * b + rho * sp * sp;
    v[1] = mu_b * b1 + 2.0 * rho * sp * sp1;
    v[2] = mu_b * b2 + 2.0 * rho * (sp1 * sp1 + sp * sp2);
}

/* The sparse barrier in one pass (ClearanceBarrier.value and .derivatives): at each of the N
 * points, each term whose screen bound less its shift is below `reach` gets its exact
 * relative margin x less its shift (an obstacle term: the signed distance of its sphere's
 * centre to its slot's shape, `scene` holding PARAMS values per slot; a self-collision term:
 * its screen value, which is exact), and where that is below the reach its truncated barrier
 * (the value, slope and curvature at the reach, at_reach[3], subtracted as a Taylor
 * polynomial) is added to L[P]; with Jc (not NULL), the term's gradient and Hessian in q are
 * (far: an empty slot's screen value; far_shape: FAR [m] of the signed distance)
 * assembled as clearance_assemble does, into grad, H and GC. The terms come in the order of
 * the points then the terms, as NumPy's way sums them. Returns how many terms were near. */
long clearance_barrier(long N, long terms, const long *a, const long *b, const long *slot,
                       const unsigned char *used, const double *radii, const double *boxes,
                       const double *scene, long params, double margin, double far,
                       double far_shape, double scale, double smooth, const double *C,
                       const double *shift,
                       long per_point, double reach, double mu_b, double delta, double rho,
                       double width, const double *at_reach, long n, long spheres,
                       const double *Jc, double *L, double *grad, double *H, double *GC)
{
    const double smooth2 = smooth * smooth, unit = 1.0 / scale;
    const long row = n * N;
    long near = 0;
    /* per point: its spheres' centres side by side (the screen reads them term after term;
     * in C's layout, one point's coordinates are N apart), and its gradient and Hessian
     * (upper triangle) summed before they are written */
    double cp[3 * spheres > 0 ? 3 * spheres : 1], jq[n > 0 ? n : 1];
    double gr[n > 0 ? n : 1], hu[n > 0 ? n * n : 1];
    for (long P = 0; P < N; ++P) {
        const double *sh = per_point ? shift + P * terms : shift;
        for (long s = 0; s < 3 * spheres; ++s)
            cp[s] = C[s * N + P];
        if (Jc) {
            for (long i = 0; i < n; ++i) {
                gr[i] = 0.0;
                for (long j = i; j < n; ++j)
                    hu[i * n + j] = 0.0;
            }
        }
        double sum = 0.0;
        long here = 0;
        for (long k = 0; k < terms; ++k) {
            const long A = a[k], B = b[k], s = slot[k];
            const double *pa = cp + 3 * A;
            double x;
            if (s >= 0) {   /* the screen: L-infinity distance to the slot's box */
                if (!used[s])
                    continue;
                const double *box = boxes + 6 * s;
                double d = fabs(pa[0] - box[0]) - box[3];
                const double d1 = fabs(pa[1] - box[1]) - box[4];
                const double d2 = fabs(pa[2] - box[2]) - box[5];
                /* (a NaN centre: its point's cost is made NaN, clearance._keep_nan) */
                if (d1 > d) d = d1;
                if (d2 > d) d = d2;
                x = (d - radii[A] - margin) * unit - sh[k];
                (void)far;
            } else {       /* a self-collision term: its screen is its margin */
                const double *pb = cp + 3 * B;
                const double e0 = pa[0] - pb[0], e1 = pa[1] - pb[1], e2 = pa[2] - pb[2];
                x = (sqrt(e0 * e0 + e1 * e1 + e2 * e2 + smooth2) - radii[A] - radii[B]
                     - margin) * unit - sh[k];
            }
            if (!(x < reach))
                continue;
            double ga[3] = {0.0, 0.0, 0.0}, gb[3] = {0.0, 0.0, 0.0};
            if (s >= 0) {
                const double sd = signed_distance(pa, scene + params * s, smooth, far_shape,
                                                  Jc ? ga : 0);
                x = (sd - radii[A] - margin) * unit - sh[k];
                if (!(x < reach))
                    continue;
                for (int i = 0; i < 3; ++i)
                    ga[i] *= unit;
            } else if (Jc) {
                const double *pb = cp + 3 * B;
                const double e0 = pa[0] - pb[0], e1 = pa[1] - pb[1], e2 = pa[2] - pb[2];
                const double len = sqrt(e0 * e0 + e1 * e1 + e2 * e2 + smooth2) * scale;
                ga[0] = e0 / len; ga[1] = e1 / len; ga[2] = e2 / len;
                gb[0] = -ga[0]; gb[1] = -ga[1]; gb[2] = -ga[2];
            }
            ++here;
            double v[3];
            barrier_terms(x, mu_b, delta, rho, width, v);
            const double hh = x - reach < 0.0 ? x - reach : 0.0;
            sum += v[0] - at_reach[0] - at_reach[1] * hh - 0.5 * at_reach[2] * hh * hh;
            if (!Jc)
                continue;
            const double w1 = v[1] - at_reach[1] - at_reach[2] * hh, w2 = v[2] - at_reach[2];
            term_gradient(n, row, spheres, P, A, B, ga, gb, w1, Jc, jq, GC);
            for (long i = 0; i < n; ++i) {
                gr[i] += w1 * jq[i];
                const double wi = w2 * jq[i];
                for (long j = i; j < n; ++j)
                    hu[i * n + j] += wi * jq[j];
            }
        }
        L[P] += sum;
        near += here;
        if (Jc && here) {
            double *g = grad + P * n, *hp = H + P * n * n;
            for (long i = 0; i < n; ++i) {
                g[i] += gr[i];
                for (long j = i; j < n; ++j) {
                    hp[i * n + j] += hu[i * n + j];
                    if (j > i)
                        hp[j * n + i] += hu[i * n + j];
                }
            }
        }
    }
    return near;
}
