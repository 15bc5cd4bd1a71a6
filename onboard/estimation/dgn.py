r"""Distributed Gauss-Newton (DGN) on the RSS-domain ML cost.

At the broadcast iterate :math:`s^k` each UAV sends, with :math:`J_i` the
Jacobian of its mean powers,

.. math::

    H_i = \frac{J_i^{\mathsf T} J_i}{\sigma_i^2}, \qquad
    g_i = \frac{J_i^{\mathsf T}\left(P_i - f_i(s^k)\right)}{\sigma_i^2},

and UAV 1 steps :math:`s^{k+1} = s^k + (\sum_i H_i)^{-1} \sum_i g_i`, projected
onto the AOI. A singular :math:`\sum_i H_i` (for instance every sample on one
line through the iterate) takes the least-squares minimum-norm step, which
leaves the uninformed direction where it is.
"""

from __future__ import annotations

import numpy as np

from .geometry import Geometry, PathLossModel
from .model import mean_rss_dbm, rss_jacobian
from .samples import UavSamples


def local_terms(
    s_k: np.ndarray, uav: UavSamples, geometry: Geometry, model: PathLossModel
) -> tuple[np.ndarray, np.ndarray]:
    """``(H_i, g_i)`` of edge ``uav`` at ``s_k``."""
    s3 = geometry.lift(s_k)
    jac = rss_jacobian(s3, uav.enu_m, uav.gamma, model.d0_m, geometry.tau)
    residual = uav.rss_dbm - mean_rss_dbm(s3, uav.enu_m, model.p0_dbm, uav.gamma, model.d0_m)
    return jac.T @ jac / uav.rss_var_db2, jac.T @ residual / uav.rss_var_db2


def fuse(s_k: np.ndarray, hessians: np.ndarray, gradients: np.ndarray, geometry: Geometry) -> np.ndarray:
    """UAV 1's Gauss-Newton step from the summed ``(N, tau, tau)`` and ``(N, tau)`` terms."""
    h = np.sum(np.asarray(hessians, dtype=float), axis=0)
    g = np.sum(np.asarray(gradients, dtype=float), axis=0)
    step = np.linalg.lstsq(h, g, rcond=1e-12)[0]
    return geometry.clip(np.asarray(s_k, dtype=float) + step)
