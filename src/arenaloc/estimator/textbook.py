"""The Kalman filter's two steps as the textbook writes them: dense NumPy, nothing structured.

These are the primitives the compiled filter's structured algebra
(:mod:`arenaloc.estimator.kernels`: ``F P F^T`` in place on the motion states, sparse scalar
updates on the upper triangle) is checked against, and the ones the dense reference filter
(:class:`arenaloc.estimator.reference.ReferenceEstimator`) calls. They know nothing of the
robot: ``F``, ``Q`` come from :func:`arenaloc.estimator.models.process_model`, ``h`` and ``H``
from the measurement models of :mod:`arenaloc.estimator.models`, ``R`` from the configuration.

Notation (Bar-Shalom, Li and Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, ch. 5; Simon, *Optimal State Estimation*, 2006, ch. 5, and ch. 13 for the
extended filter; FilterPy's
``KalmanFilter`` documentation follows the same): state ``x`` (n,), covariance ``P`` (n, n),
transition ``F``, process noise ``Q``, measurement ``z`` with prediction ``h = h(x)``, Jacobian
``H = dh/dx`` and noise ``R``. For an extended filter ``F`` and ``H`` are the Jacobians at the
current estimate, and ``F x`` stands for the model's own propagation (here the model is linear
in the state between readings, so the two are the same).

A measurement may be scalar (``H`` of shape (n,), ``R``, ``z``, ``h`` numbers: every update of
this filter) or a vector (``H`` (m, n), ``R`` (m, m), ``z``, ``h`` (m,)).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def predict(x: ArrayLike, P: ArrayLike, F: ArrayLike, Q: ArrayLike) -> tuple[Array, Array]:
    """The prediction step: ``x' = F x``, ``P' = F P F^T + Q``.

    With the linearised model ``x_{k+1} = F x_k + w_k``, ``w_k ~ N(0, Q)`` independent of the
    error of ``x_k``, the predicted error ``e' = F e + w`` has covariance
    ``E[e' e'^T] = F E[e e^T] F^T + E[w w^T] = F P F^T + Q`` (the cross terms vanish by the
    independence; Bar-Shalom et al. 2001, ch. 5; Simon 2006, §5.1).

    Returns new arrays (``x``, ``P`` are not changed); ``P'`` is not symmetrised, so a caller
    sees whatever asymmetry rounding leaves.
    """
    x, P, F, Q = (np.asarray(a, dtype=float) for a in (x, P, F, Q))
    return F @ x, F @ P @ F.T + Q


def innovation_variance(P: ArrayLike, H: ArrayLike, R: ArrayLike | float) -> Array | float:
    """``S = H P H^T + R``: the covariance of the innovation ``z - h`` (a number for a scalar
    measurement). The innovation ``nu = H e + v`` of an estimate with error ``e`` (covariance ``P``)
    and a measurement noise ``v`` (covariance ``R``) independent of it has exactly this covariance
    (Bar-Shalom et al. 2001, ch. 5); ``nu^T S^-1 nu`` is the NIS the gates test."""
    P, H = np.asarray(P, dtype=float), np.asarray(H, dtype=float)
    if H.ndim == 1:
        return float(H @ (P @ H)) + float(R)
    return H @ (P @ H.T) + np.asarray(R, dtype=float)


def kalman_gain(P: ArrayLike, H: ArrayLike, S: ArrayLike | float) -> Array:
    """The optimal gain ``K = P H^T S^-1`` (``S`` from :func:`innovation_variance`): the ``K`` that
    minimises the trace of the updated covariance of :func:`joseph_form` (set its derivative with
    respect to ``K``, ``-2 (I - K H) P H^T + 2 K R``, to zero; Simon 2006, §5.1).

    For a scalar measurement (``H`` of shape (n,)) ``K`` is (n,) and ``S`` a number, and ``K`` is
    the division ``P H^T / S``; for a vector one ``K`` (n, m) solves ``K S = P H^T`` (``S`` is
    symmetric), no inverse formed.
    """
    P, H = np.asarray(P, dtype=float), np.asarray(H, dtype=float)
    if H.ndim == 1:
        return P @ H / float(S)
    return np.linalg.solve(np.asarray(S, dtype=float), H @ P.T).T  # S K^T = H P^T


def joseph_form(x: ArrayLike, P: ArrayLike, K: ArrayLike, H: ArrayLike, R: ArrayLike | float,
                innovation: ArrayLike | float) -> tuple[Array, Array]:
    """The update with a given gain ``K``: ``x' = x + K nu``,
    ``P' = (I - K H) P (I - K H)^T + K R K^T`` (``nu = z - h``, the innovation).

    The updated error is ``e' = e - K (H e + v) = (I - K H) e - K v``, whose covariance is the
    Joseph form above for *any* gain (Bucy and Joseph, 1968; Simon 2006, §5.1; Bar-Shalom et al.
    2001, ch. 5). With the optimal gain it equals the short ``(I - K H) P``, but
    unlike it the Joseph form is a sum of a congruence of ``P`` and a Gram matrix, so it stays
    symmetric positive semi-definite in floating point, and it stays right for a gain that is not
    the optimal one (the reference filter's late-gyro heading term). FilterPy's
    ``KalmanFilter.update`` forms the same expression.

    Returns new arrays; ``P'`` is not symmetrised.
    """
    x, P, K, H = (np.asarray(a, dtype=float) for a in (x, P, K, H))
    n = x.shape[0]
    if H.ndim == 1:  # scalar measurement: K H and K R K^T are outer products
        IKH = np.eye(n) - np.outer(K, H)
        return x + K * float(innovation), IKH @ P @ IKH.T + float(R) * np.outer(K, K)
    IKH = np.eye(n) - K @ H
    return x + K @ np.asarray(innovation, dtype=float), IKH @ P @ IKH.T + K @ np.asarray(R, dtype=float) @ K.T


def joseph_update(x: ArrayLike, P: ArrayLike, H: ArrayLike, R: ArrayLike | float, z: ArrayLike | float,
                  h: ArrayLike | float) -> tuple[Array, Array]:
    """The Kalman update of ``(x, P)`` with measurement ``z``, predicted ``h``, Jacobian ``H`` and
    noise ``R``, in the Joseph form: ``S = H P H^T + R`` (:func:`innovation_variance`),
    ``K = P H^T S^-1`` (:func:`kalman_gain`), ``x' = x + K (z - h)``,
    ``P' = (I - K H) P (I - K H)^T + K R K^T`` (:func:`joseph_form`).

    No gate and no check: ``S`` must be positive (definite). An angle's innovation must be wrapped
    by the caller, who then passes ``z - h`` as ``z`` and 0 as ``h``.
    """
    S = innovation_variance(P, H, R)
    K = kalman_gain(P, H, S)
    if np.ndim(H) == 1:
        innovation = float(z) - float(h)
    else:
        innovation = np.asarray(z, dtype=float) - np.asarray(h, dtype=float)
    return joseph_form(x, P, K, H, R, innovation)
