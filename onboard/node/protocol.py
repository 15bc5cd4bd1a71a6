"""Each method's protocol between the edge UAVs and UAV 1, without sockets.

The two roles are small state machines with the lifecycle of a MAVProxy module:
``on_ready`` once the node has its samples, ``on_value`` for every decoded value
from the cluster link, ``tick`` with the time. They call ``send(value)`` to put a
link value on the cluster link (the runtime encodes it and returns the bytes it
put on air) and UAV 1 calls ``publish(fix)`` after every round.

Protocol
--------

Iterative methods (DMM, DSCA, DGN), round ``k = 0, 1, ..., K-1``: UAV 1
broadcasts its iterate ``s_k`` with the round number; each edge answers with its
reply tagged with the same round; UAV 1 collects until every edge has answered or
``round_timeout_s`` has passed, re-broadcasting to the edges that have not
answered every ``resend_s``. An edge that gets the broadcast of a round it has
already answered sends the same reply again (the first was lost), so a
re-broadcast costs each edge no new work.

One-round methods (DEF, DEM, average) and the centralized reference (ML): each
edge sends its value (its raw samples for ML) as soon as it has all its samples.
UAV 1 collects from the moment the run starts until every edge's value is in or
``round_timeout_s`` has passed.

The run starts when UAV 1 has its own samples and every edge has reported, in its
NODE_STATUS, that it has its own; or ``start_timeout_s`` after UAV 1 had its
samples, whichever is first.

Missing and late replies
------------------------

When the collection ends with some edge replies missing, UAV 1 fuses the replies
that arrived together with its own: the mean of DMM, the sample-weighted mean of
DSCA, the information sums of DGN and DEF, the weights of DEM and the average are
taken over the UAVs that replied, so they renormalise by construction. The fix is
then flagged partial and lists its contributors. A reply that arrives after its
round closed is stale and dropped; a reply for a round not yet broadcast is from
the future and dropped; a second reply from the same sender for the same round
(or a second value in a one-round method) is a duplicate and dropped; a value
from a system that is not an edge of the mission, or of a type this method does
not use, is dropped. Every drop is counted by reason in ``rejects``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..estimation.linkvalues import BitWidths, PositionBroadcast, RawSamples
from ..estimation.methods import Method
from ..estimation.samples import UavSamples
from ..mavlink.codec import NodeStatus, RawSamplesChunk, chunk_report, reassemble

#: The reply type of each iterative method, and the value type of each one-round method.
_REPLY_TYPE = {
    "dmm": "DmmUpdate",
    "dsca": "DscaUpdate",
    "dgn": "DgnTerms",
    "def": "DefEstimate",
    "dem": "DemEstimate",
    "avg": "LocalEstimate",
    "ml": "RawSamplesChunk",
}

#: Node states, as NODE_STATUS carries them.
COLLECTING, READY, RUNNING, DONE, FAILED = "collecting", "ready", "running", "done", "failed"


@dataclass(frozen=True)
class ProtocolTiming:
    """Seconds of the node's own clock."""

    start_timeout_s: float = 30.0
    round_timeout_s: float = 3.0
    resend_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("start_timeout_s", "round_timeout_s", "resend_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")


@dataclass
class Spent:
    """What the run has put on the cluster link so far, as UAV 1 accounts it.

    A broadcast counts once per edge it is addressed to, as the paper counts it;
    a reply counts once when it arrives.
    """

    paper_bits: int = 0
    payload_bits: int = 0
    air_bytes: int = 0

    def add(self, value, bits: BitWidths, air_bytes: int, copies: int = 1) -> None:
        if isinstance(value, RawSamplesChunk):
            paper = payload = value.count * 4 * bits.p
        else:
            paper, payload = value.paper_bits(bits), value.payload_bits(bits)
        self.paper_bits += copies * paper
        self.payload_bits += copies * payload
        self.air_bytes += copies * air_bytes


@dataclass(frozen=True, eq=False)
class Fix:
    """UAV 1's fused estimate after a round."""

    s_enu_m: np.ndarray
    rounds_done: int
    final: bool
    partial: bool
    contributors: tuple[int, ...]
    spent: Spent


Send = Callable[[object], int]


class EdgeProtocol:
    """An edge UAV's side: answer broadcasts, or send the one value once ready."""

    def __init__(self, method: Method, uav_id: int, send: Send):
        self.method = method
        self.uav_id = uav_id
        self.send = send
        self.state = COLLECTING
        self.round = 0
        self.rejects: Counter[str] = Counter()
        self._samples: UavSamples | None = None
        self._replies: dict[int, object] = {}

    def on_ready(self, samples: UavSamples, now_s: float) -> None:
        if self._samples is not None:
            return
        self._samples = samples
        self.state = READY
        if not self.method.iterative:
            self.send(self.method.edge(samples, None))
            self.state = RUNNING

    def on_value(self, value, now_s: float) -> None:
        if isinstance(value, NodeStatus):
            if value.sender == self.method.mission.central_id and value.state == DONE:
                self.state = DONE
            return
        if not isinstance(value, PositionBroadcast) or not self.method.iterative:
            self.rejects["unexpected_value"] += 1
            return
        if self._samples is None:
            self.rejects["broadcast_before_ready"] += 1
            return
        k = value.round
        if k in self._replies:
            self.rejects["repeated_broadcast"] += 1
            self.send(self._replies[k])
            return
        if self._replies and k < max(self._replies):
            self.rejects["stale_broadcast"] += 1
            return
        reply = self.method.edge(self._samples, value)
        self._replies = {k: reply}  # only the latest round can be asked for again
        self.round = k
        self.state = RUNNING
        self.send(reply)

    def tick(self, now_s: float) -> None:
        """Nothing runs on time at an edge: it only answers."""

    @property
    def done(self) -> bool:
        return self.state == DONE


@dataclass
class _Collection:
    """The replies of one round (or of the one round of a one-round method)."""

    round: int
    opened_s: float
    last_sent_s: float
    replies: dict[int, object] = field(default_factory=dict)
    chunks: dict[int, dict[int, RawSamplesChunk]] = field(default_factory=dict)


class CentralProtocol:
    """UAV 1's side: start the run, broadcast, collect, fuse and publish."""

    def __init__(
        self,
        method: Method,
        rounds: int,
        init_enu_m: np.ndarray | None,
        bits: BitWidths,
        timing: ProtocolTiming,
        send: Send,
        publish: Callable[[Fix], None],
    ):
        mission = method.mission
        if rounds < 1:
            raise ValueError(f"rounds must be at least 1, got {rounds}")
        self.method = method
        self.rounds = rounds if method.iterative else 1
        self.s_enu_m = method.geometry.centre_m if init_enu_m is None else np.asarray(init_enu_m, dtype=float)
        self.bits = bits
        self.timing = timing
        self.send = send
        self.publish = publish
        self.uav_id = mission.central_id
        self.edges: tuple[int, ...] = mission.uav_ids[1:]
        self.state = COLLECTING
        self.round = 0
        self.spent = Spent()
        self.rejects: Counter[str] = Counter()
        self.fixes: list[Fix] = []
        self._samples: UavSamples | None = None
        self._ready_s: float | None = None
        self._edges_ready: set[int] = set()
        self._early: dict[int, object] = {}
        self._early_chunks: dict[int, dict[int, RawSamplesChunk]] = {}
        self._open: _Collection | None = None

    # -- inputs

    def on_ready(self, samples: UavSamples, now_s: float) -> None:
        if self._samples is None:
            self._samples = samples
            self._ready_s = now_s
            self.state = READY

    def on_value(self, value, now_s: float, air_bytes: int = 0) -> None:
        if isinstance(value, NodeStatus):
            if value.sender in self.edges and value.state in (READY, RUNNING, DONE):
                self._edges_ready.add(value.sender)
            return
        sender = getattr(value, "sender", None)
        if sender not in self.edges:
            self.rejects["unknown_sender"] += 1
            return
        if type(value).__name__ != _REPLY_TYPE[self.method.name]:
            self.rejects["wrong_method"] += 1
            return
        if self.state == DONE:
            self.rejects["after_the_run"] += 1
            return
        if self.method.iterative:
            self._on_reply(value, air_bytes)
        elif isinstance(value, RawSamplesChunk):
            self._on_chunk(value, air_bytes)
        else:
            replies = self._open.replies if self._open is not None else self._early
            if sender in replies:
                self.rejects["duplicate"] += 1
                return
            replies[sender] = value
            self.spent.add(value, self.bits, air_bytes)

    def _on_reply(self, value, air_bytes: int) -> None:
        c = self._open
        if c is None or value.round > c.round:
            self.rejects["future_round"] += 1
        elif value.round < c.round:
            self.rejects["stale_round"] += 1
        elif value.sender in c.replies:
            self.rejects["duplicate"] += 1
        else:
            c.replies[value.sender] = value
            self.spent.add(value, self.bits, air_bytes)

    def _on_chunk(self, chunk: RawSamplesChunk, air_bytes: int) -> None:
        chunks = (self._open.chunks if self._open is not None else self._early_chunks).setdefault(chunk.sender, {})
        if chunks and next(iter(chunks.values())).total != chunk.total:
            self.rejects["inconsistent_chunk"] += 1
            return
        if chunk.first_index in chunks:
            self.rejects["duplicate"] += 1
            return
        chunks[chunk.first_index] = chunk
        self.spent.add(chunk, self.bits, air_bytes)

    # -- time

    def tick(self, now_s: float) -> None:
        if self.state in (COLLECTING, DONE, FAILED):
            return
        if self.state == READY:
            all_ready = self._edges_ready.issuperset(self.edges)
            if all_ready or now_s - self._ready_s >= self.timing.start_timeout_s:
                self._open_round(0, now_s)
            return
        c = self._open
        if self._answered(c) == set(self.edges) or now_s - c.opened_s >= self.timing.round_timeout_s:
            self._close_round(now_s)
        elif self.method.iterative and now_s - c.last_sent_s >= self.timing.resend_s:
            self._broadcast(c, now_s, copies=len(set(self.edges) - set(c.replies)))

    def _answered(self, c: _Collection) -> set[int]:
        if self.method.name != "ml":
            return set(c.replies)
        return {s for s, chunks in c.chunks.items() if chunk_report(chunks.values()).complete}

    def _open_round(self, k: int, now_s: float) -> None:
        self.state = RUNNING
        self.round = k
        c = _Collection(k, now_s, now_s)
        if k == 0:
            c.replies, self._early = self._early, {}
            c.chunks, self._early_chunks = self._early_chunks, {}
        self._open = c
        if self.method.iterative:
            self._broadcast(c, now_s, copies=len(self.edges))

    def _broadcast(self, c: _Collection, now_s: float, copies: int) -> None:
        """One frame on the shared channel; the paper counts it once per edge it is meant for
        (every edge the first time, the edges still missing on a re-broadcast)."""
        value = PositionBroadcast(c.round, self.s_enu_m)
        self.spent.add(value, self.bits, self.send(value), copies=copies)
        c.last_sent_s = now_s

    def _close_round(self, now_s: float) -> None:
        c = self._open
        m = self.method
        broadcast = PositionBroadcast(c.round, self.s_enu_m) if m.iterative else None
        own = m.edge(self._samples, broadcast)
        if m.name == "ml":
            replies = [own] + [self._raw(e, c.chunks[e]) for e in self.edges if e in c.chunks]
        else:
            replies = [own] + [c.replies[e] for e in self.edges if e in c.replies]
        contributors = tuple(r.sender for r in replies)
        self.s_enu_m = m.fuse(self.s_enu_m, c.round, replies)
        final = c.round + 1 >= self.rounds
        fix = Fix(self.s_enu_m, c.round + 1, final, len(contributors) < 1 + len(self.edges), contributors,
                  Spent(self.spent.paper_bits, self.spent.payload_bits, self.spent.air_bytes))
        self.fixes.append(fix)
        self._open = None
        if final:
            self.state = DONE
        else:
            self._open_round(c.round + 1, now_s)
        self.publish(fix)

    @staticmethod
    def _raw(sender: int, chunks: dict[int, RawSamplesChunk]) -> RawSamples:
        if chunk_report(chunks.values()).complete:
            return reassemble(chunks.values())
        ordered = [chunks[i] for i in sorted(chunks)]
        return RawSamples(sender, np.concatenate([c.enu_m for c in ordered]), np.concatenate([c.rss_dbm for c in ordered]))

    @property
    def done(self) -> bool:
        return self.state == DONE

