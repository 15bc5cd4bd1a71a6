"""Bits on the link per round, read off the per-trial protocol itself.

The counts are those ``swarmloc estimate`` reports: one round of each method is
played with :func:`onboard.estimation.methods.run` on one trial, and its link
values are summed. Sizes do not depend on the data, so one trial and one round
give every trial and every round.
"""

from __future__ import annotations

from onboard.estimation.geometry import Geometry, PathLossModel
from onboard.estimation.linkvalues import BitWidths
from onboard.estimation.methods import Mission, MethodOptions, make_method, run
from onboard.estimation.samples import UavSamples

from .trials import draw_trials


def bits_per_round(
    name: str, uavs: list[UavSamples], geometry: Geometry, model: PathLossModel, options: MethodOptions, bits: BitWidths
) -> tuple[int, int]:
    """``(paper_bits, payload_bits)`` of one round of method ``name``."""
    result = run(make_method(name, Mission.of(geometry, model, uavs), options), uavs, rounds=1)
    first = result.rounds[0]
    return first.paper_bits(bits), first.payload_bits(bits)


def study_bits(study, bits: BitWidths) -> dict[int, dict[str, tuple[int, int]]]:
    """Per UAV count of ``study``, per method, the bits of one round, from the study's first trial."""
    cfg = study.scenario
    first = draw_trials(cfg, study.seed, 0, 1)
    model = PathLossModel(cfg.p0_dbm, cfg.d0_m)
    out = {}
    for n in study.counts:
        uavs = first.first_uavs(n).batch.uavs(0)
        out[n] = {m: bits_per_round(m, uavs, cfg.geometry, model, study.options, bits) for m in study.methods}
    return out
