"""Estimate writers: MATLAB ``.mat`` (``X_Est``, ``P_Est``), CSV, and TUM trajectory files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..estimator.batch import Estimate
from ..estimator.state import STATE_NAMES, X, Y, YAW


def write_estimate_mat(est: Estimate, path: str | Path) -> Path:
    """``X_Est`` (N x 8), ``P_Est`` (8 x 8 x N, as MATLAB users index it) and ``t`` (N x 1).

    With a diagonal-only covariance the file has ``P_diag`` (N x 8) instead of ``P_Est``.
    """
    import scipy.io

    path = Path(path)
    data = {"X_Est": est.X, "t": est.t_s[:, None], "state_names": np.array(STATE_NAMES, dtype=object),
            "frame_yaw_offset_rad": est.frame_yaw_offset_rad}
    if est.P is not None and est.P.ndim == 3:
        data["P_Est"] = np.transpose(est.P, (1, 2, 0))
    elif est.P is not None:
        data["P_diag"] = est.P
    scipy.io.savemat(path, data, do_compression=True)
    return path


def write_estimate_csv(est: Estimate, path: str | Path) -> Path:
    """One row per timebase row: time, the 8 states, and the standard deviation of each."""
    path = Path(path)
    cols = [est.t_s[:, None], est.X]
    header = ["time_s", *STATE_NAMES]
    if est.P is not None:
        var = np.einsum("nii->ni", est.P) if est.P.ndim == 3 else est.P
        cols.append(np.sqrt(np.maximum(var, 0.0)))
        header += [f"std_{n}" for n in STATE_NAMES]
    np.savetxt(path, np.hstack(cols), delimiter=",", header=",".join(header), comments="", fmt="%.9g")
    return path


def write_tum(est: Estimate, path: str | Path) -> Path:
    """TUM trajectory: ``timestamp tx ty tz qx qy qz qw`` per row (z = 0, rotation about z)."""
    path = Path(path)
    half = 0.5 * est.X[:, YAW]
    n = est.t_s.size
    table = np.column_stack([est.t_s, est.X[:, X], est.X[:, Y], np.zeros(n), np.zeros(n), np.zeros(n),
                             np.sin(half), np.cos(half)])
    np.savetxt(path, table, fmt="%.9f", delimiter=" ")
    return path
