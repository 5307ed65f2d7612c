r"""Multiple shooting for the two-point boundary-value problem of the PMP system.

Unknowns: the costates at :math:`t_0` and the full state-costate :math:`z_k = (q, v, p_q, p_v)` at
the start of every other segment. Equations: continuity :math:`\Phi_k(z_k) = z_{k+1}` and the goal
state :math:`(q, v)(\Phi_{N-1}(z_{N-1})) = (q_T, v_T)`. Each flow :math:`\Phi_k` is a fixed number
of RK4 steps of the canonical Hamiltonian vector field; its Jacobian comes from the variational
equation integrated by the same RK4 stages, which is exactly the derivative of the discrete flow
(so Newton converges quadratically). Segments are short: under gravity the flow of a UR5-sized arm
amplifies errors roughly like :math:`e^{3t}`.

The Newton step is damped by a backtracking line search on :math:`\|r\|_2`; steps that produce
non-finite values are halved. A solution is called converged only when the largest residual
(continuity and boundary, in the units of :math:`z`) is below ``tol``.

Kernels: the vector field and its Jacobian are CasADi functions, either interpreted (SX virtual
machine) or compiled C (:mod:`riemannian_planner.compiled.codegen`); the RK4 chain and the map over
segments are thin MX graphs over them. Where the field's Jacobian is compiled for the vector
units (:mod:`riemannian_planner.compiled.vectorised`), the segments with their variational equation
advance side by side instead (:meth:`ShootingKernels.evaluate`).

Size: multiple shooting is one algorithm: the kernels that integrate the segments with their
variational equation, the Newton iteration on them and the dense sampling of a solution share
one discretisation.
"""
from __future__ import annotations

import dataclasses
import warnings
from typing import Callable, Optional

import casadi as ca
import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .compiled.banded import solve_banded
from .compiled.codegen import BufferedCall, ParallelMap
from .pmp import OptimalControlSystem

__all__ = ['ShootingSettings', 'ShootingKernels', 'BVPSolution', 'solve_bvp']


@dataclasses.dataclass(frozen=True)
class ShootingSettings:
    """Settings of the multiple-shooting Newton solver.

    Attributes:
        segments: number of shooting segments N.
        substeps: RK4 steps per segment.
        tol: convergence threshold on the largest residual.
        max_iterations: Newton iterations per solve.
        max_segment_time: upper bound on a segment's length [s]; more segments are used for
            long durations.
    """

    segments: int = 20
    substeps: int = 4
    tol: float = 1e-10
    max_iterations: int = 40
    max_segment_time: float = 0.1

    def segments_for(self, duration: float) -> int:
        return max(self.segments, int(np.ceil(duration / self.max_segment_time)))


class ShootingKernels:
    """The CasADi building blocks of shooting for one :class:`OptimalControlSystem`.

    ``field(z, s, mu) -> (dz, L)`` and ``field_jac(z, s, mu) -> (dz, A, L)``, with
    ``A = d(dz)/dz`` shape (4n, 4n); ``field`` and ``field_jac`` may be given as compiled
    replacements (:mod:`riemannian_planner.compiled.codegen`), and so may whole segments
    (``segments``: {(substeps, jacobian): compiled :meth:`segment`}), which takes the RK4 chain
    out of the MX virtual machine.
    """

    # Segments x RK4 steps x (4n)^3 from which segments are split over threads.
    PARALLEL_WORK = 100_000

    def __init__(self, system: OptimalControlSystem, field=None, field_jac=None,
                 segments=None, threads: int = 1, vector_field_jac=None):
        self.system = system
        # field_jac_dense compiled for the vector units (riemannian_planner.compiled.vectorised):
        # then the segments with their variational equation advance side by side (evaluate()).
        self.vector_field_jac = vector_field_jac
        self.threads = max(1, int(threads))
        n = system.n
        self.n = n
        z, s, mu = ca.SX.sym('z', 4 * n), ca.SX.sym('s'), ca.SX.sym('mu')
        dz, L = system.vector_field(z, s, mu)
        self.field = field or ca.Function('field', [z, s, mu], [dz, L],
                                          ['z', 's', 'mu'], ['dz', 'L'])
        self.field_jac = field_jac or ca.Function(
            'field_jac', [z, s, mu], [dz, ca.jacobian(dz, z), L],
            ['z', 's', 'mu'], ['dz', 'A', 'L'])
        self._field_sx = (z, s, mu, dz, L)
        self._cache = {('segment', k[0], k[1]): f for k, f in (segments or {}).items()}

    def field_jac_dense(self) -> ca.Function:
        """``field_jac`` with a dense A (SX, what the vector code is generated from)."""
        z, s, mu, dz, L = self._field_sx
        return ca.Function('field_jac_dense', [z, s, mu],
                           [dz, ca.densify(ca.jacobian(dz, z)), L])

    def evaluate(self, Z: np.ndarray, h: float, s: float, mu: float, substeps: int,
                 jacobian: bool):
        """The segments from the nodes Z (N, 4n), each of length h: (z_end (N, 4n), their
        state transition matrices (N, 4n, 4n) or None, costs (N,)).

        With the vector field's Jacobian in vector code, the segments with their
        variational equation run side by side, stage after stage: the field and its Jacobian
        at all N stage points in one call, the variational products as one stacked matrix
        product (the same RK4 stages as :meth:`segment`, so the same discrete flow to
        rounding).
        """
        N, m = Z.shape
        if jacobian and self.vector_field_jac is not None:
            return self._evaluate_side_by_side(Z, h, s, mu, substeps)
        f = self.segments_call(substeps, N, jacobian)
        z_end, Phi, cost = f(Z.T, h, s, mu)
        Phi = Phi.reshape(m, N, m).transpose(1, 0, 2) if jacobian else None
        return z_end.T, Phi, cost.ravel()

    def _evaluate_side_by_side(self, Z, h, s, mu, substeps):
        N, m = Z.shape
        key = ('vector', N)
        call = self._cache.get(key)
        if call is None:
            call = self._cache[key] = self.vector_field_jac.map(N)
        dt = h / substeps
        z = np.array(Z, dtype=float)
        Phi = np.broadcast_to(np.eye(m), (N, m, m)).copy()
        cost = np.zeros(N)

        def stage(x):
            dz, A, L = call.raw(x.T, s, mu)  # A: every point's column-major m x m
            return dz.reshape(N, m).copy(), A.reshape(N, m, m).transpose(0, 2, 1), L.copy()

        for _ in range(substeps):
            k1, A1, l1 = stage(z)
            K1 = A1 @ Phi
            k2, A2, l2 = stage(z + dt / 2 * k1)
            K2 = A2 @ (Phi + dt / 2 * K1)
            k3, A3, l3 = stage(z + dt / 2 * k2)
            K3 = A3 @ (Phi + dt / 2 * K2)
            k4, A4, l4 = stage(z + dt * k3)
            K4 = A4 @ (Phi + dt * K3)
            Phi = Phi + dt / 6 * (K1 + 2 * K2 + 2 * K3 + K4)
            z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            cost = cost + dt / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        return z, Phi, cost

    @staticmethod
    def segment_name(substeps: int, jacobian: bool) -> str:
        return f'segment{substeps}' + ('_jac' if jacobian else '')

    def segment(self, substeps: int, jacobian: bool) -> ca.Function:
        """(z, h, s, mu) -> (z_end, Phi, cost): ``substeps`` RK4 steps of length h/substeps."""
        key = ('segment', substeps, jacobian)
        if key in self._cache:
            return self._cache[key]
        m = 4 * self.n
        z0, h = ca.MX.sym('z', m), ca.MX.sym('h')
        s, mu = ca.MX.sym('s'), ca.MX.sym('mu')
        dt = h / substeps
        z, cost = z0, 0
        Phi = ca.MX.eye(m)
        for _ in range(substeps):
            if jacobian:
                k1, A1, l1 = self.field_jac(z, s, mu)
                K1 = A1 @ Phi
                z2 = z + dt / 2 * k1
                k2, A2, l2 = self.field_jac(z2, s, mu)
                K2 = A2 @ (Phi + dt / 2 * K1)
                z3 = z + dt / 2 * k2
                k3, A3, l3 = self.field_jac(z3, s, mu)
                K3 = A3 @ (Phi + dt / 2 * K2)
                z4 = z + dt * k3
                k4, A4, l4 = self.field_jac(z4, s, mu)
                K4 = A4 @ (Phi + dt * K3)
                Phi = Phi + dt / 6 * (K1 + 2 * K2 + 2 * K3 + K4)
            else:
                k1, l1 = self.field(z, s, mu)
                k2, l2 = self.field(z + dt / 2 * k1, s, mu)
                k3, l3 = self.field(z + dt / 2 * k2, s, mu)
                k4, l4 = self.field(z + dt * k3, s, mu)
            z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            cost = cost + dt / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        f = ca.Function(self.segment_name(substeps, jacobian), [z0, h, s, mu], [z, Phi, cost],
                        ['z', 'h', 's', 'mu'], ['z_end', 'Phi', 'cost'])
        self._cache[key] = f
        return f

    def segments_call(self, substeps: int, count: int, jacobian: bool):
        """:meth:`segments_map` evaluated on NumPy arrays (see BufferedCall); segments with
        their variational equation are split over ``threads`` threads (ParallelMap)."""
        key = ('call', substeps, count, jacobian)
        if key not in self._cache:
            # Split only where it pays: handing half the segments to another thread costs
            # 0.3-0.4 ms (two-link arm, 20 segments: 0.6 ms in one thread, 0.9 ms split;
            # UR5 joints 1-3 with 4 RK4 steps: 2.4 ms against 2.0 ms; 6-joint UR5: 1.7x).
            work = count * substeps * (4 * self.n) ** 3
            if jacobian and self.threads > 1 and work >= self.PARALLEL_WORK:
                self._cache[key] = ParallelMap(self.segment(substeps, jacobian), count,
                                               self.threads)
            else:
                self._cache[key] = BufferedCall(self.segments_map(substeps, count, jacobian))
        return self._cache[key]

    def segments_map(self, substeps: int, count: int, jacobian: bool) -> ca.Function:
        key = ('map', substeps, count, jacobian)
        if key not in self._cache:
            self._cache[key] = self.segment(substeps, jacobian).map(count)
        return self._cache[key]


@dataclasses.dataclass
class BVPSolution:
    """Outcome of one Newton solve.

    Attributes:
        converged: residual below tolerance.
        nodes: z at the N+1 node times, shape (N+1, 4n).
        times: node times, shape (N+1,).
        residual: largest residual reached.
        iterations: Newton iterations.
        segment_cost: integral of the running cost on each segment, shape (N,).
        segment_stm: the segments' state transition matrices d z(t_k+1) / d z(t_k), shape
            (N, 4n, 4n) (only filled on convergence).
        message: why it stopped.
    """

    converged: bool
    nodes: np.ndarray
    times: np.ndarray
    residual: float
    iterations: int
    segment_cost: np.ndarray
    segment_stm: Optional[np.ndarray]
    message: str
    s: float = 1.0
    mu: float = 0.0
    substeps: int = 4  # RK4 steps per segment of the discretisation solved


def _evaluate(kernels, settings, Z, h, s, mu, jacobian):
    return kernels.evaluate(Z, h, s, mu, settings.substeps, jacobian)


_JACOBIAN_PATTERN = {}
# Unknowns up to which a singular Newton system is solved by dense least squares (18 MB).
DENSE_FALLBACK = 1500


def shooting_jacobian(Phi: np.ndarray, n: int):
    """The multiple-shooting Jacobian in coordinates (rows, cols, values), never dense.

    Unknowns: the start costates, then z_1..z_{N-1}; residuals: z_end,k - z_k+1 for k < N - 1,
    then the goal's (q, v). So row block k holds Phi_k at z_k's columns (only the costate
    columns for k = 0, only the (q, v) rows for the last block) and -I at z_k+1's: block
    bidiagonal, banded. Phi: the segments' state transition matrices, shape (N, 4n, 4n).
    """
    N, m = Phi.shape[0], 4 * n
    key = (N, n)
    if key not in _JACOBIAN_PATTERN:
        ks, a_s, bs, rows, cols = [], [], [], [], []
        for k in range(N):
            height = m if k < N - 1 else 2 * n
            first = 2 * n if k == 0 else 0
            a, b = np.meshgrid(np.arange(height), np.arange(first, m), indexing='ij')
            ks.append(np.full(a.size, k))
            a_s.append(a.ravel())
            bs.append(b.ravel())
            rows.append(m * k + a.ravel())
            cols.append(b.ravel() - 2 * n if k == 0 else 2 * n + m * (k - 1) + b.ravel())
        gather = (np.concatenate(ks), np.concatenate(a_s), np.concatenate(bs))
        eye = np.arange(m * (N - 1))  # -I at z_k+1, k < N - 1
        _JACOBIAN_PATTERN[key] = (gather, np.concatenate(rows + [eye]),
                                  np.concatenate(cols + [2 * n + eye]))
    gather, rows, cols = _JACOBIAN_PATTERN[key]
    vals = np.concatenate([Phi[gather], -np.ones(m * (N - 1))])
    return rows, cols, vals


# A Levenberg-Marquardt solve that has not cut its residual tenfold in this many iterations has
# stalled (on a spurious minimum of ||r||); the caller then tries a better guess.
STALL_WINDOW = 8


def _residual(Z, z_end, goal, n):
    r = np.empty(Z.shape[0] * 4 * n - 2 * n)
    m = 4 * n
    N = Z.shape[0]
    r[:m * (N - 1)] = (z_end[:-1] - Z[1:]).ravel()
    r[m * (N - 1):] = z_end[-1, :2 * n] - goal
    return r


def _norm(r: np.ndarray) -> float:
    """|r|, inf (without an overflow warning) for a trial step that diverged to huge values."""
    with np.errstate(over='ignore'):
        return float(np.linalg.norm(r))


def solve_bvp(kernels: ShootingKernels, start: np.ndarray, goal: np.ndarray, duration: float,
              guess: np.ndarray, s: float = 1.0, mu: float = 0.0,
              settings: ShootingSettings = ShootingSettings(),
              should_stop: Optional[Callable[[], bool]] = None,
              on_iteration: Optional[Callable[[int, float], None]] = None,
              levenberg_marquardt: bool = False) -> BVPSolution:
    """Solve the BVP by damped Newton on the multiple-shooting equations.

    Args:
        kernels: the system's shooting kernels.
        start: (q0, v0), shape (2n,).
        goal: (qT, vT), shape (2n,).
        duration: T [s].
        guess: initial z at the N node times t_0..t_{N-1}, shape (N, 4n) (its first 2n entries
            of row 0 are replaced by ``start``).
        s: homotopy parameter.
        mu: limit-penalty weight.
        settings: the Newton solver's settings (RK4 steps per segment, tolerance, iterations).
        should_stop: polled between iterations; True stops the solve (not converged).
        on_iteration: called with (iteration, residual) after each iteration.
        levenberg_marquardt: when the Newton direction gives no descent, take
            Levenberg-Marquardt steps instead of stopping (for a guess from another method,
            which should converge; a continuation step would rather fail fast and shorten).
    """
    n = kernels.n
    m = 4 * n
    Z = np.array(guess, dtype=float, copy=True)
    N = Z.shape[0]
    Z[0, :2 * n] = start
    h = duration / N
    times = np.linspace(0.0, duration, N + 1)
    nu = m * N - 2 * n

    def unpack(x):
        Zx = Z.copy()
        Zx[0, 2 * n:] = x[:2 * n]
        Zx[1:] = x[2 * n:].reshape(N - 1, m)
        return Zx

    x = np.concatenate([Z[0, 2 * n:], Z[1:].ravel()])
    if should_stop is not None and should_stop():  # before the first (costly) evaluation
        return BVPSolution(converged=False, nodes=np.vstack([Z, np.full(m, np.nan)]),
                           times=times, residual=float('inf'), iterations=0,
                           segment_cost=np.full(N, np.nan), segment_stm=None,
                           message='stopped', s=s, mu=mu, substeps=settings.substeps)
    z_end, Phi, cost = _evaluate(kernels, settings, unpack(x), h, s, mu, True)
    r = _residual(unpack(x), z_end, goal, n)
    res = np.max(np.abs(r)) if np.all(np.isfinite(r)) else np.inf
    message = 'maximum iterations reached'
    it = 0
    converged = res < settings.tol
    history = [res]
    lm_lambda = 1e-3
    # J is block bidiagonal: row block k holds Phi_k at z_k's columns and -I at z_{k+1}'s.
    lower, upper = (2 * m - 2 * n - 1, 2 * n + m - 1) if N > 1 else (nu - 1, nu - 1)
    while not converged and it < settings.max_iterations:
        if should_stop is not None and should_stop():
            message = 'stopped'
            break
        if not np.isfinite(res):
            message = 'non-finite residual at the initial guess'
            break
        rows, cols, vals = shooting_jacobian(Phi, n)
        J = None  # as a sparse matrix, built only for the fallbacks
        if not np.all(np.isfinite(vals)):
            # A segment's flow blew up (a wild initial path: the exhaustive search's, at its
            # bumps of pi): no Newton step from here (least squares would not converge).
            message = 'non-finite Jacobian'
            break
        try:
            dx = solve_banded(rows, cols, vals, -r, lower, upper)
        except (np.linalg.LinAlgError, ValueError):
            # Singular: the least-squares step (dense while small, as it is exact).
            J = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(nu, nu))
            if nu <= DENSE_FALLBACK:
                dx = np.linalg.lstsq(J.toarray(), -r, rcond=None)[0]
            else:
                dx = scipy.sparse.linalg.lsqr(J, -r, atol=1e-14, btol=1e-14)[0]
        norm0 = np.linalg.norm(r)
        alpha = 1.0
        accepted = False
        while alpha > 1e-4:
            if should_stop is not None and should_stop():
                break
            x_new = x + alpha * dx
            z_new, _, _ = _evaluate(kernels, settings, unpack(x_new), h, s, mu, False)
            r_new = _residual(unpack(x_new), z_new, goal, n)
            if np.all(np.isfinite(r_new)) and \
                    _norm(r_new) <= (1 - 1e-4 * alpha) * norm0:
                accepted = True
                break
            alpha *= 0.5
        if not accepted and levenberg_marquardt:
            # Far from a solution the Newton direction may not decrease ||r||: take
            # Levenberg-Marquardt steps (J'J + lam diag(J'J)) dx = -J'r instead, which do for
            # a large enough lam (a scaled gradient step), and retry Newton next iteration.
            if J is None:
                J = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(nu, nu))
            JtJ = (J.T @ J).tocsc()
            g = J.T @ r
            diag = JtJ.diagonal()
            scale = np.maximum(diag, 1e-12 * max(1.0, np.max(diag)))
            while lm_lambda < 1e12 and not accepted:
                if should_stop is not None and should_stop():
                    break
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter('error', scipy.sparse.linalg.MatrixRankWarning)
                        dx = scipy.sparse.linalg.spsolve(
                            (JtJ + scipy.sparse.diags(lm_lambda * scale)).tocsc(), -g)
                    if not np.all(np.isfinite(dx)):
                        raise np.linalg.LinAlgError('singular')
                except (np.linalg.LinAlgError, scipy.sparse.linalg.MatrixRankWarning,
                        RuntimeError):
                    lm_lambda *= 10.0
                    continue
                x_new = x + dx
                z_new, _, _ = _evaluate(kernels, settings, unpack(x_new), h, s, mu, False)
                r_new = _residual(unpack(x_new), z_new, goal, n)
                if np.all(np.isfinite(r_new)) and _norm(r_new) < norm0:
                    accepted = True
                    lm_lambda = max(lm_lambda / 10.0, 1e-9)
                else:
                    lm_lambda *= 10.0
        it += 1
        if not accepted:
            message = 'no descent along the Newton' + (
                ' or Levenberg-Marquardt directions' if levenberg_marquardt else ' direction')
            break
        x = x_new
        z_end, Phi, cost = _evaluate(kernels, settings, unpack(x), h, s, mu, True)
        r = _residual(unpack(x), z_end, goal, n)
        res = np.max(np.abs(r)) if np.all(np.isfinite(r)) else np.inf
        if on_iteration is not None:
            on_iteration(it, res)
        converged = res < settings.tol
        history.append(res)
        if levenberg_marquardt and not converged and len(history) > STALL_WINDOW and \
                history[-1] > 0.1 * history[-1 - STALL_WINDOW]:
            message = f'stalled (residual down less than 10x in {STALL_WINDOW} iterations)'
            break
    Zs = unpack(x)
    nodes = np.vstack([Zs, z_end[-1]])
    if converged:
        message = 'converged'
    return BVPSolution(converged=converged, nodes=nodes, times=times, residual=float(res),
                       iterations=it, segment_cost=cost,
                       segment_stm=Phi if converged else None, message=message, s=s, mu=mu,
                       substeps=settings.substeps)


def dense_samples(kernels: ShootingKernels, sol: BVPSolution, t: np.ndarray,
                  substeps: Optional[int] = None) -> tuple:
    """z(t) and the cumulative cost at the times ``t``, integrated from the preceding node.

    ``substeps``: RK4 steps from a node to a sample; default: those the solution was solved
    with.

    Returns (Z shape (len(t), 4n), cumulative cost shape (len(t),)).
    """
    substeps = substeps or sol.substeps
    t = np.asarray(t, dtype=float)
    N = len(sol.times) - 1
    h = sol.times[1] - sol.times[0]
    k = np.clip(np.floor(t / h + 1e-12).astype(int), 0, N - 1)
    dt = t - sol.times[k]
    f = kernels.segments_call(substeps, len(t), False)  # each sample its own (z, dt)
    z0 = sol.nodes[k]
    z, _, c = f(z0.T, dt[None, :], sol.s, sol.mu)
    base = np.concatenate([[0.0], np.cumsum(sol.segment_cost)])
    return z.T, base[k] + c.ravel()


def fit_costates(kernels: ShootingKernels, guess: np.ndarray, goal: np.ndarray,
                 duration: float, s: float = 1.0, mu: float = 0.0,
                 settings: ShootingSettings = ShootingSettings(), iterations: int = 2,
                 ) -> np.ndarray:
    """Costates consistent with given node states: segment-wise two-point problems.

    With the states x_k = (q, v)(t_k) of every node held fixed (e.g. from a direct solution),
    each segment's costate p_k is found so that the segment's flow ends at the next node's state:
    N independent, short (so nearly linear) shooting problems of size 2n, solved together by
    Newton. The result is a far better starting point for :func:`solve_bvp` than costates
    estimated by differentiating the direct solution, which needs its jerk.

    Args:
        guess: (N, 4n) node values; the costates are the initial guess.
        goal: (q, v) at T, the state the last segment must reach.
        iterations: Newton iterations at most. Two are enough to seed :func:`solve_bvp`: with
            8 instead, the bench problems and 10 random 6-joint UR5 problems needed the same
            Newton iterations afterwards and reached the same costs.

    Returns:
        The (N, 4n) node values with fitted costates.
    """
    n = kernels.n
    Z = np.array(guess, dtype=float, copy=True)
    N = Z.shape[0]
    h = duration / N
    targets = np.vstack([Z[1:, :2 * n], goal[None, :]])
    for _ in range(iterations):
        z_end, Phi, _ = _evaluate(kernels, settings, Z, h, s, mu, True)
        r = z_end[:, :2 * n] - targets
        if not np.all(np.isfinite(r)):
            break
        if np.max(np.abs(r)) < settings.tol:
            break
        Jk = np.asarray(Phi)[:, :2 * n, 2 * n:]
        try:
            Z[:, 2 * n:] -= np.linalg.solve(Jk, r[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # a singular segment: least squares for that one
            for k in range(N):
                try:
                    Z[k, 2 * n:] -= np.linalg.solve(Jk[k], r[k])
                except np.linalg.LinAlgError:
                    if np.all(np.isfinite(Jk[k])):
                        Z[k, 2 * n:] -= np.linalg.lstsq(Jk[k], r[k], rcond=None)[0]
    return Z
