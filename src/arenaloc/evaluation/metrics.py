"""Accuracy of an estimate against ground truth. No plotting imports here.

Position RMSE is over every row with finite ground-truth position (as the course graded it);
yaw RMSE over rows whose ground-truth quaternion is valid, errors wrapped to (-180, 180] degrees.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..estimator.state import X, Y, YAW
from ..log import GroundTruth


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped to (-180, 180]."""
    return 180.0 - np.mod(180.0 - np.asarray(a, dtype=float), 360.0)


@dataclass(frozen=True)
class Accuracy:
    """Headline accuracy figures of one run."""

    position_rmse_m: float
    yaw_rmse_deg: float
    max_position_error_m: float
    final_position_error_m: float
    position_samples: int
    yaw_samples: int
    excluded_position_rows: int
    excluded_yaw_rows: int

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)


def position_error_m(X_est: np.ndarray, truth: GroundTruth) -> np.ndarray:
    """Euclidean x-y error per row (NaN where ground truth is not finite)."""
    d = X_est[:, [X, Y]] - truth.position_m[:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def yaw_error_deg(X_est: np.ndarray, truth: GroundTruth) -> np.ndarray:
    """Wrapped yaw error per row in degrees (NaN where the quaternion is invalid)."""
    return wrap_deg(np.degrees(X_est[:, YAW] - truth.yaw_rad()))


def accuracy(X_est: np.ndarray, truth: GroundTruth) -> Accuracy:
    """Position and yaw RMSE, max and final position error."""
    pe = position_error_m(X_est, truth)
    ye = yaw_error_deg(X_est, truth)
    pok = np.isfinite(pe)
    yok = np.isfinite(ye)
    pe_ok = pe[pok]
    return Accuracy(
        position_rmse_m=float(np.sqrt(np.mean(pe_ok**2))) if pe_ok.size else float("nan"),
        yaw_rmse_deg=float(np.sqrt(np.mean(ye[yok] ** 2))) if yok.any() else float("nan"),
        max_position_error_m=float(pe_ok.max()) if pe_ok.size else float("nan"),
        final_position_error_m=float(pe_ok[-1]) if pe_ok.size else float("nan"),
        position_samples=int(pok.sum()),
        yaw_samples=int(yok.sum()),
        excluded_position_rows=int((~pok).sum()),
        excluded_yaw_rows=int((~yok).sum()),
    )
