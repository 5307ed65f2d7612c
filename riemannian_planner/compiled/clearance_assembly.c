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
