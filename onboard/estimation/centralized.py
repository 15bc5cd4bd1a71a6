r"""Centralized maximum likelihood, the reference every distributed method is held to.

UAV 1 receives every sample and minimises the RSS-domain cost of all of them,

.. math::

    \hat s = \arg\min_{s \in A} \sum_i \sum_j \frac{\left(P_{ij} - f_{ij}(s)\right)^2}{\sigma_i^2},

first on the AOI grid, then by Levenberg-Marquardt from the best node.
"""

from __future__ import annotations

import numpy as np

from .geometry import Geometry, PathLossModel
from .samples import SampleBlock
from .search import grid_search, refine


def estimate(block: SampleBlock, geometry: Geometry, model: PathLossModel, grid_step_m: float) -> np.ndarray:
    return refine(grid_search(geometry, model, block, grid_step_m), geometry, model, block)
