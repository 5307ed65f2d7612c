r"""The second-order certificate of a PMP extremal: no conjugate point on :math:`(0, T]`."""
from __future__ import annotations

import numpy as np

from ..shooting import BVPSolution

__all__ = ['CONJUGATE_POINT_RATIO', 'no_conjugate_point']


# Below this ratio of extreme singular values, the state part of the orthonormal basis counts as
# singular: a conjugate point, or too close to one to tell.
CONJUGATE_POINT_RATIO = 1e-10


def no_conjugate_point(sol: BVPSolution, n: int) -> bool:
    r"""Second-order test: :math:`\det \partial x(t_k)/\partial p(0) \neq 0` at every node.

    For fixed end states the Jacobi (accessory) problem has a conjugate point where the map
    :math:`W(t) = \partial x(t)/\partial p(0)` from the initial costate to the state
    :math:`x = (q, v)` becomes singular. :math:`W` itself is useless numerically on stiff
    problems: with joint friction the costates grow like :math:`e^{t\,\lambda(M^{-1}D)}` (a UR5
    wrist: about :math:`e^{30 t}`), so its singular values spread over dozens of decades
    although it is far from singular. The test therefore follows the Lagrangian plane the
    columns of :math:`\partial z(t)/\partial p(0)` span, in an orthonormal basis
    :math:`Y_k = [X_k; P_k]` that is re-orthonormalised (QR, positive diagonal) after every
    segment: :math:`W(t_k) = X_k R`, with :math:`R` a product of triangular factors of positive
    determinant, so :math:`\det W(t_k)` has the sign of :math:`\det X_k`, and :math:`X_k` is
    singular exactly when :math:`W(t_k)` is, but is conditioned by the geometry, not by the
    growth rates. Required: one sign of :math:`\det X_k` on :math:`(0, T]` and
    :math:`\sigma_{min}(X_k) > 10^{-10} \sigma_{max}(X_k)`.
    """
    Phi = sol.segment_stm
    if Phi is None or not np.all(np.isfinite(Phi)):
        return False
    m = 4 * n
    Y = np.zeros((m, 2 * n))
    Y[2 * n:] = np.eye(2 * n)  # p(0) perturbed, x(0) fixed
    X = np.empty((len(Phi), 2 * n, 2 * n))
    for k, P in enumerate(Phi):
        Y = P @ Y
        X[k] = Y[:2 * n]
        Q, R = np.linalg.qr(Y)
        Y = Q * np.sign(np.diag(R))  # positive diagonal of R: det R > 0
    sv = np.linalg.svd(X, compute_uv=False)  # all nodes' at once
    if not np.all(sv[:, -1] > CONJUGATE_POINT_RATIO * sv[:, 0]):
        return False
    return len(set(np.linalg.slogdet(X)[0])) == 1
