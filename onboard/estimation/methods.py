"""Every method split into its two roles: what an edge UAV computes, what UAV 1 fuses.

A :class:`Method` is a thin wrapper over the pure functions of its module. Its
``edge`` turns one UAV's samples (and, for iterative methods, UAV 1's broadcast)
into the link value that UAV sends; its ``fuse`` turns the replies of a round
into UAV 1's next estimate. UAV 1 measures too: it computes its own reply with
``edge`` and never sends it. :func:`run` plays the whole protocol in one process;
the cluster nodes call the same ``edge`` and ``fuse`` across a real link.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import centralized, dgn, dmm, dsca, fusion
from .geometry import Geometry, PathLossModel
from .linkvalues import (
    BitWidths,
    DefEstimate,
    DemEstimate,
    DgnTerms,
    DmmUpdate,
    DscaUpdate,
    LocalEstimate,
    PositionBroadcast,
    RawSamples,
)
from .samples import SampleBlock, UavSamples


@dataclass(frozen=True)
class Mission:
    """What every node knows before take-off: the AOI, the model, and each UAV's plan.

    ``uav_ids[0]`` is UAV 1, the central UAV.
    """

    geometry: Geometry
    model: PathLossModel
    uav_ids: tuple[int, ...]
    sample_counts: tuple[int, ...]
    gammas: tuple[float, ...]
    rss_vars_db2: tuple[float, ...]

    @classmethod
    def of(cls, geometry: Geometry, model: PathLossModel, uavs: Sequence[UavSamples]) -> "Mission":
        return cls(
            geometry,
            model,
            tuple(u.uav_id for u in uavs),
            tuple(u.count for u in uavs),
            tuple(float(u.gamma) for u in uavs),
            tuple(float(u.rss_var_db2) for u in uavs),
        )

    @property
    def n_uavs(self) -> int:
        return len(self.uav_ids)

    @property
    def k_total(self) -> int:
        return sum(self.sample_counts)

    @property
    def central_id(self) -> int:
        return self.uav_ids[0]

    def index(self, uav_id: int) -> int:
        return self.uav_ids.index(uav_id)


@dataclass(frozen=True)
class MethodOptions:
    grid_step_m: float = 200.0
    refine: bool = False
    alpha0: float = dsca.DEFAULT_ALPHA0
    epsilon: float = dsca.DEFAULT_EPSILON


class Method(ABC):
    name: str
    iterative: bool

    def __init__(self, mission: Mission, options: MethodOptions = MethodOptions()):
        self.mission = mission
        self.options = options

    @property
    def geometry(self) -> Geometry:
        return self.mission.geometry

    @property
    def model(self) -> PathLossModel:
        return self.mission.model

    @abstractmethod
    def edge(self, uav: UavSamples, broadcast: PositionBroadcast | None):
        """The link value ``uav`` sends in reply to ``broadcast`` (``None`` for one-round methods)."""

    @abstractmethod
    def fuse(self, s_prev: np.ndarray, round_index: int, replies: Sequence) -> np.ndarray:
        """UAV 1's estimate after round ``round_index`` from the replies that arrived."""


class DmmMethod(Method):
    name, iterative = "dmm", True

    def edge(self, uav, broadcast):
        m = self.mission
        s = dmm.edge_update(broadcast.s_enu_m, uav, self.geometry, self.model, m.n_uavs, m.k_total)
        return DmmUpdate(uav.uav_id, broadcast.round, s)

    def fuse(self, s_prev, round_index, replies):
        return dmm.fuse(np.stack([r.s_enu_m for r in replies]), self.geometry)


class DscaMethod(Method):
    name, iterative = "dsca", True

    def edge(self, uav, broadcast):
        s = dsca.surrogate_minimiser(broadcast.s_enu_m, uav, self.geometry, self.model)
        return DscaUpdate(uav.uav_id, broadcast.round, s)

    def fuse(self, s_prev, round_index, replies):
        counts = [self.mission.sample_counts[self.mission.index(r.sender)] for r in replies]
        alpha = dsca.step_size(round_index, self.options.alpha0, self.options.epsilon)
        return dsca.fuse(s_prev, np.stack([r.s_enu_m for r in replies]), counts, alpha, self.geometry)


class DgnMethod(Method):
    name, iterative = "dgn", True

    def edge(self, uav, broadcast):
        h, g = dgn.local_terms(broadcast.s_enu_m, uav, self.geometry, self.model)
        return DgnTerms(uav.uav_id, broadcast.round, h, g)

    def fuse(self, s_prev, round_index, replies):
        return dgn.fuse(
            s_prev, np.stack([r.hessian for r in replies]), np.stack([r.gradient for r in replies]), self.geometry
        )


class _LocalEstimateMethod(Method):
    iterative = False

    def local(self, uav: UavSamples) -> np.ndarray:
        return fusion.local_estimate(uav, self.geometry, self.model, self.options.grid_step_m, self.options.refine)


class DefMethod(_LocalEstimateMethod):
    name = "def"

    def edge(self, uav, broadcast):
        s = self.local(uav)
        return DefEstimate(uav.uav_id, s, fusion.local_fim(s, uav, self.geometry, self.model))

    def fuse(self, s_prev, round_index, replies):
        return fusion.fuse_def(np.stack([r.s_enu_m for r in replies]), np.stack([r.fim for r in replies]), self.geometry)


class DemMethod(_LocalEstimateMethod):
    name = "dem"

    def edge(self, uav, broadcast):
        s = self.local(uav)
        return DemEstimate(uav.uav_id, s, fusion.dem_weight(fusion.local_fim(s, uav, self.geometry, self.model)))

    def fuse(self, s_prev, round_index, replies):
        return fusion.fuse_dem(np.stack([r.s_enu_m for r in replies]), [r.weight for r in replies], self.geometry)


class AverageMethod(_LocalEstimateMethod):
    name = "avg"

    def edge(self, uav, broadcast):
        return LocalEstimate(uav.uav_id, self.local(uav))

    def fuse(self, s_prev, round_index, replies):
        return fusion.fuse_average(np.stack([r.s_enu_m for r in replies]), self.geometry)


class CentralizedMethod(Method):
    """The reference: every edge forwards its raw samples once."""

    name, iterative = "ml", False

    def edge(self, uav, broadcast):
        return RawSamples(uav.uav_id, uav.enu_m, uav.rss_dbm)

    def fuse(self, s_prev, round_index, replies):
        m = self.mission
        uavs = []
        for r in replies:
            i = m.index(r.sender)
            uavs.append(UavSamples(r.sender, np.zeros(len(r.rss_dbm)), r.enu_m, r.rss_dbm, m.gammas[i], m.rss_vars_db2[i]))
        return centralized.estimate(SampleBlock.of(uavs), self.geometry, self.model, self.options.grid_step_m)


METHODS: dict[str, type[Method]] = {
    cls.name: cls
    for cls in (CentralizedMethod, DmmMethod, DgnMethod, DscaMethod, DefMethod, DemMethod, AverageMethod)
}


def make_method(name: str, mission: Mission, options: MethodOptions = MethodOptions()) -> Method:
    try:
        return METHODS[name](mission, options)
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose from {', '.join(METHODS)}") from None


@dataclass
class Round:
    """What crossed the link in one round, and UAV 1's estimate after it."""

    broadcasts: list = field(default_factory=list)
    replies: list = field(default_factory=list)
    estimate: np.ndarray | None = None

    @property
    def on_link(self) -> list:
        return self.broadcasts + self.replies

    def paper_bits(self, bits: BitWidths) -> int:
        return sum(v.paper_bits(bits) for v in self.on_link)

    def payload_bits(self, bits: BitWidths) -> int:
        return sum(v.payload_bits(bits) for v in self.on_link)


@dataclass
class Run:
    method: str
    init: np.ndarray
    rounds: list[Round]

    @property
    def estimate(self) -> np.ndarray:
        return self.rounds[-1].estimate

    @property
    def history(self) -> list[np.ndarray]:
        """The starting point, then the fused estimate after each round."""
        return [self.init] + [r.estimate for r in self.rounds]


def run(method: Method, uavs: Sequence[UavSamples], rounds: int = 1, init: np.ndarray | None = None) -> Run:
    """Play ``method``'s protocol over ``uavs`` in one process.

    The first UAV is UAV 1. Iterative methods run ``rounds`` rounds of broadcast
    and reply; the others run one round whatever ``rounds`` says. Each broadcast
    is counted once per edge that receives it, as the paper counts it.
    """
    geometry = method.geometry
    s = geometry.centre_m if init is None else np.asarray(init, dtype=float)
    if s.shape != (geometry.tau,):
        raise ValueError(f"init: need {geometry.tau} coordinates, got {s.size}")
    if rounds < 1:
        raise ValueError("rounds: must be at least 1")
    central, edges = uavs[0], uavs[1:]
    out = Run(method.name, s, [])
    for k in range(rounds if method.iterative else 1):
        rnd = Round()
        broadcast = None
        if method.iterative:
            broadcast = PositionBroadcast(k, s)
            rnd.broadcasts = [broadcast] * len(edges)
        rnd.replies = [method.edge(u, broadcast) for u in edges]
        s = method.fuse(s, k, [method.edge(central, broadcast)] + rnd.replies)
        rnd.estimate = s
        out.rounds.append(rnd)
    return out
