"""Overlapping Allan deviation of a rate signal, and what it says about the noise.

Readings arrive unevenly (packets are lost), so the rate is integrated over physical time with
zero-order hold into an angle ``theta(t)``, sampled on a uniform grid of the median reading
interval ``tau0``; then for cluster time ``tau = m tau0``

    sigma^2(tau) = sum_k (theta[k+2m] - 2 theta[k+m] + theta[k])^2 / (2 tau^2 (N - 2m))

(IEEE Std 952 overlapping estimator). Angle random walk ``N`` is read off the -1/2 slope
(``sigma = N / sqrt(tau)``, so ``N = sigma(1 s)`` on that line); bias instability is the minimum
of the curve divided by ``sqrt(2 ln 2 / pi) = 0.664``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .common import Estimate

#: sigma_min / B for flicker (bias-instability) noise.
BIAS_INSTABILITY_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)


@dataclass(frozen=True, eq=False)
class AllanResult:
    """Allan deviation curve and the noise terms read off it.

    Attributes
    ----------
    tau_s, adev, adev_err : ndarray
        Cluster times [s], Allan deviation [unit], and its approximate one-sigma error
        (``adev / sqrt(2 (N / m - 1))``).
    tau0_s : float
        Grid spacing (median interval of the readings, physical time).
    arw : Estimate
        Angle random walk [unit * sqrt(s)], e.g. rad/sqrt(s) for a gyro.
    bias_instability : Estimate
        Bias instability [unit]; ``bias_instability_reached`` is False when the curve is still
        falling at the longest cluster time (the value is then an upper bound).
    tau_bias_instability_s : float
        Where the minimum lies.
    """

    tau_s: np.ndarray
    adev: np.ndarray
    adev_err: np.ndarray
    tau0_s: float
    arw: Estimate
    bias_instability: Estimate
    tau_bias_instability_s: float
    bias_instability_reached: bool
    source: str
    segment: tuple[float, float] | None

    def at(self, tau_s: float) -> float:
        """Allan deviation at ``tau_s`` (log-log interpolation of the curve)."""
        return float(np.exp(np.interp(np.log(tau_s), np.log(self.tau_s), np.log(self.adev))))

    def to_dict(self) -> dict:
        """JSON-ready dict (curve included)."""
        return {
            "tau_s": self.tau_s.tolist(), "adev": self.adev.tolist(), "adev_err": self.adev_err.tolist(),
            "tau0_s": self.tau0_s, "arw": self.arw.to_dict(), "bias_instability": self.bias_instability.to_dict(),
            "tau_bias_instability_s": self.tau_bias_instability_s,
            "bias_instability_reached": self.bias_instability_reached,
            "adev_at_1s": self.at(1.0) if self.tau_s[0] <= 1.0 <= self.tau_s[-1] else None,
            "source": self.source, "segment": None if self.segment is None else list(self.segment),
        }


def integrated_angle(t_phys: np.ndarray, rate: np.ndarray, tau0_s: float) -> np.ndarray:
    """``theta`` on a uniform grid from ``t_phys[0]``: zero-order-hold integral of ``rate``."""
    t = np.asarray(t_phys, float)
    r = np.asarray(rate, float)
    cum = np.r_[0.0, np.cumsum(r[:-1] * np.diff(t))]
    grid = np.arange(t[0], t[-1] + 1e-12, tau0_s)
    # The integral is piecewise linear between readings, so linear interpolation is exact.
    return np.interp(grid, t, cum)


def allan_deviation(t_phys: np.ndarray, rate: np.ndarray, taus_per_decade: int = 10,
                    tau0_s: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Overlapping Allan deviation of ``rate`` sampled at ``t_phys``.

    Returns ``tau_s, adev, adev_err, tau0_s``. Cluster sizes are log-spaced integers up to a
    third of the record and always include ``tau = 1 s`` when the record allows.
    """
    t = np.asarray(t_phys, float)
    if tau0_s is None:
        tau0_s = float(np.median(np.diff(t)))
    theta = integrated_angle(t, rate, tau0_s)
    n = theta.size
    m_max = (n - 1) // 3
    if m_max < 1:
        raise ValueError("record too short for an Allan deviation")
    ms = np.unique(np.round(np.logspace(0, math.log10(m_max), max(2, int(taus_per_decade * math.log10(m_max)) + 1)))
                   .astype(int))
    m1 = int(round(1.0 / tau0_s))
    if 1 <= m1 <= m_max:
        ms = np.unique(np.r_[ms, m1])
    adev = np.empty(ms.size)
    for i, m in enumerate(ms):
        d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
        tau = m * tau0_s
        adev[i] = math.sqrt(np.sum(d * d) / (2.0 * tau * tau * d.size))
    taus = ms * tau0_s
    clusters = (n - 1) / ms
    err = adev / np.sqrt(2.0 * np.maximum(clusters - 1.0, 1.0))
    return taus, adev, err, tau0_s


def noise_terms(taus: np.ndarray, adev: np.ndarray, err: np.ndarray, n: int, source: str,
                segment: tuple[float, float] | None, unit: str = "rad/s") -> tuple[Estimate, Estimate, float, bool]:
    """Angle random walk and bias instability from an Allan curve.

    ARW: least-squares fit of a line of slope -1/2 (in log-log) through the points whose local
    slope is within 0.25 of -1/2 and ``tau <= 10 s`` (all points up to 1 s when none qualify).
    """
    lt, la = np.log(taus), np.log(adev)
    slope = np.gradient(la, lt)
    sel = (np.abs(slope + 0.5) < 0.25) & (taus <= 10.0)
    if sel.sum() < 2:
        sel = taus <= 1.0
    logn = float(np.mean(la[sel] + 0.5 * lt[sel]))
    arw = math.exp(logn)
    rel = float(np.median(err[sel] / adev[sel])) if sel.any() else math.nan
    arw_e = Estimate(arw, arw * rel / math.sqrt(max(1, sel.sum() / 3)), n, source, segment, f"{unit}*sqrt(s)",
                     f"slope -1/2 fit over tau {taus[sel].min():.3g}-{taus[sel].max():.3g} s")
    k = int(np.argmin(adev))
    reached = k < adev.size - 1
    b = adev[k] / BIAS_INSTABILITY_FACTOR
    bi = Estimate(float(b), float(err[k] / BIAS_INSTABILITY_FACTOR), n, source, segment, unit,
                  "min Allan deviation / 0.664" + ("" if reached else " (still falling: upper bound)"))
    return arw_e, bi, float(taus[k]), bool(reached)


def allan(t_phys: np.ndarray, rate: np.ndarray, source: str, segment: tuple[float, float] | None,
          unit: str = "rad/s") -> AllanResult:
    """Allan deviation and noise terms of a stationary record."""
    taus, adev, err, tau0 = allan_deviation(t_phys, rate)
    arw, bi, tau_b, reached = noise_terms(taus, adev, err, int(np.size(rate)), source, segment, unit)
    return AllanResult(taus, adev, err, tau0, arw, bi, tau_b, reached, source, segment)
