"""The shared wireless medium on its own (docs/guide/channel.md): slotted ALOHA, CSMA and TDMA stations, simulated and in closed form.

One broadcast medium for N stations (robots); a frame's airtime is
``T = 8 bytes / bitrate``. What ``etswarm channel`` measures, to check the
medium against theory before it carries a run:

- ``slotted_aloha``: slots of one airtime; a backlogged station sends in a
  slot with probability ``p``; a slot is a success when exactly one station
  sends. Finite-population throughput ``S = N p (1 − p)^(N−1)``.
- ``csma``: carrier sense with a single backoff stage and no retry (broadcast
  frames have no ACK, as in 802.11). A waiting station's counter, drawn
  uniformly in [0, cw − 1], counts down by one per *virtual slot* — an idle
  slot of ``slot_s``, or a busy period of ``T + difs_s`` — and the station
  sends when it reaches 0; stations at 0 in the same virtual slot collide.
  Saturated, this is Bianchi's model with one stage: ``τ = 2/(cw + 1)``,
  ``P_tr = 1 − (1 − τ)^N``, ``P_s = N τ (1 − τ)^(N−1) / P_tr``,
  ``S = P_s P_tr T / ((1 − P_tr) slot_s + P_tr (T + difs_s))``; each station's
  counter runs independently of the others', so the model is exact here.
- ``tdma``: a round of N slots of ``tdma_slot_s``; station j sends only in its
  own slot: no collision, a wait instead. With a new frame arriving at each
  station in a slot with probability p (one frame held, a newer one replacing
  it), ``S = (1 − (1 − p)^N) T / tdma_slot_s``.

Throughput is the fraction of time the medium carries a frame that is received.
Pure computation (numba); every draw from one seeded stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

MACS = ("slotted_aloha", "csma", "tdma")


@dataclass(frozen=True)
class Medium:
    """A medium's settings: its MAC, its bitrate [bit/s], a frame's size [bytes] and the MAC's parameters."""

    mac: str
    bitrate_bps: float
    frame_bytes: int
    p: float = 0.1  # slotted ALOHA: the probability a backlogged station sends in a slot
    cw: int = 32  # CSMA: the contention window [slots]
    slot_s: float = 20e-6  # CSMA: an idle slot [s]
    difs_s: float = 50e-6  # CSMA: the gap after a busy medium [s]
    tdma_slot_s: float | None = None  # TDMA: a station's slot [s] (default: one frame's airtime)

    @property
    def airtime_s(self) -> float:
        """T, one frame's airtime [s]."""
        return 8.0 * self.frame_bytes / self.bitrate_bps

    @property
    def tdma_slot(self) -> float:
        return self.airtime_s if self.tdma_slot_s is None else self.tdma_slot_s

    @classmethod
    def of(cls, channel, frame_bytes: int) -> "Medium":
        """The medium of a scenario's ``[channel]`` with frames of ``frame_bytes``."""
        return cls(mac=channel.mac, bitrate_bps=channel.bitrate_bps, frame_bytes=frame_bytes, p=channel.p,
                   cw=channel.cw, slot_s=channel.slot_s, difs_s=channel.difs_s, tdma_slot_s=channel.tdma_slot_s)

    def problem(self) -> str | None:
        """Why this medium cannot work (a TDMA slot shorter than a frame), or None."""
        if self.mac == "tdma" and self.tdma_slot < self.airtime_s:
            return (f"channel.tdma_slot_s = {self.tdma_slot_s:g} s is shorter than a frame's airtime "
                    f"({self.airtime_s:.4g} s: {self.frame_bytes} bytes at {self.bitrate_bps:g} bit/s)")
        return None


# ----------------------------------------------------------------------------- theory


def aloha_throughput(n: int, p: float) -> float:
    """Finite-population slotted ALOHA: ``S = N p (1 − p)^(N−1)``."""
    return n * p * (1.0 - p) ** (n - 1)


def aloha_collision(n: int, p: float) -> float:
    """The probability that a frame a station sends collides: ``1 − (1 − p)^(N−1)``."""
    return 1.0 - (1.0 - p) ** (n - 1)


def bianchi(n: int, cw: int, airtime_s: float, slot_s: float, difs_s: float) -> tuple[float, float]:
    """Saturated broadcast CSMA with a single backoff stage (Bianchi): ``(S, collision probability of a sent
    frame)``."""
    tau = 2.0 / (cw + 1)
    p_tr = 1.0 - (1.0 - tau) ** n
    p_s = n * tau * (1.0 - tau) ** (n - 1) / p_tr
    s = p_s * p_tr * airtime_s / ((1.0 - p_tr) * slot_s + p_tr * (airtime_s + difs_s))
    return s, 1.0 - (1.0 - tau) ** (n - 1)


def tdma_throughput(n: int, p: float | None, airtime_s: float, slot_s: float) -> float:
    """TDMA: ``(1 − (1 − p)^N) T / slot`` with a frame arriving per station and slot with probability p
    (saturated, p None: ``T / slot``)."""
    busy = 1.0 if p is None else 1.0 - (1.0 - p) ** n
    return busy * airtime_s / slot_s


def theory(medium: Medium, n: int, load: float | None) -> tuple[float, float] | None:
    """``(throughput, collision probability)`` in closed form for ``n`` stations at ``load`` (None:
    saturated), or None where there is none (CSMA that is not saturated)."""
    if medium.mac == "slotted_aloha":
        p = medium.p if load is None else load
        return aloha_throughput(n, p), aloha_collision(n, p)
    if medium.mac == "csma":
        if load is not None:
            return None
        return bianchi(n, medium.cw, medium.airtime_s, medium.slot_s, medium.difs_s)
    return tdma_throughput(n, load, medium.airtime_s, medium.tdma_slot), 0.0


# ----------------------------------------------------------------------------- simulation


@dataclass
class Measured:
    """What a simulation of the medium measured."""

    throughput: float  # fraction of time carrying a received frame
    collision_probability: float  # of the frames sent, the fraction that collided
    delays_s: np.ndarray  # each received frame's wait, from its arrival (saturated: from the station's last
    #                       frame) to the end of its airtime [s]
    sent: int
    received: int
    superseded: int  # frames replaced in a station's queue by a newer one before they were sent
    time_s: float


@njit(cache=True, error_model="numpy")
def _aloha(n, p, slots, seed):
    np.random.seed(seed)
    since = np.zeros(n, dtype=np.int64)  # slots since each station's head frame became its head
    delays = np.zeros(slots, dtype=np.int64)
    got = 0
    sent = 0
    collided = 0
    tx = np.zeros(n, dtype=np.bool_)
    for _ in range(slots):
        k = 0
        for j in range(n):
            tx[j] = np.random.random() < p
            if tx[j]:
                k += 1
        sent += k
        if k == 1:
            for j in range(n):
                if tx[j]:
                    delays[got] = since[j] + 1
                    got += 1
                    since[j] = -1
        elif k > 1:
            collided += k
            for j in range(n):
                if tx[j]:
                    since[j] = -1  # (no retry: the station's next frame)
        for j in range(n):
            since[j] += 1
    return got, sent, collided, delays[:got]


@njit(cache=True, error_model="numpy")
def _csma(n, cw, airtime, slot, difs, load, saturated, horizon, seed):
    """Virtual slots until ``horizon`` [s]. Returns (received, sent, collided, superseded, time, delays)."""
    np.random.seed(seed)
    has = np.ones(n, dtype=np.bool_) if saturated else np.zeros(n, dtype=np.bool_)
    arrived = np.zeros(n)  # when each station's waiting frame arrived [s]
    counter = np.zeros(n, dtype=np.int64)
    for j in range(n):
        counter[j] = np.random.randint(0, cw)
    cap = int(horizon / (airtime + difs)) + 16
    delays = np.zeros(cap)
    tx = np.zeros(n, dtype=np.bool_)
    t = 0.0
    got = sent = collided = superseded = 0
    while t < horizon:
        k = 0
        for j in range(n):
            tx[j] = has[j] and counter[j] == 0
            if tx[j]:
                k += 1
        if k == 0:
            dur = slot
        else:
            dur = airtime + difs
            sent += k
            if k > 1:
                collided += k
        for j in range(n):
            if tx[j]:  # sent: its next frame (if any) draws a fresh counter, which counts from the next slot
                if k == 1 and got < cap:
                    delays[got] = t + airtime - arrived[j]
                    got += 1
                if saturated:
                    arrived[j] = t + airtime  # its next frame waits from now
                else:
                    has[j] = False
                counter[j] = np.random.randint(0, cw)
            elif has[j] and counter[j] > 0:  # one virtual slot passes: a waiting station counts down
                counter[j] -= 1
        if not saturated:  # a frame arrives at each station with probability load per virtual slot
            for j in range(n):
                if np.random.random() < load:
                    if has[j]:
                        superseded += 1  # (the newer estimate replaces the waiting one; its backoff goes on)
                    else:
                        has[j] = True
                        counter[j] = np.random.randint(0, cw)
                    arrived[j] = t + dur
        t += dur
    return got, sent, collided, superseded, t, delays[:got]


@njit(cache=True, error_model="numpy")
def _tdma(n, load, saturated, rounds, seed):
    """Rounds of n slots; returns (received, superseded, delays in slots)."""
    np.random.seed(seed)
    has = np.ones(n, dtype=np.bool_) if saturated else np.zeros(n, dtype=np.bool_)
    arrived = np.zeros(n, dtype=np.int64)  # the slot each waiting frame arrived in
    delays = np.zeros(rounds * n, dtype=np.int64)
    got = superseded = 0
    for s in range(rounds * n):
        if not saturated:
            for j in range(n):
                if np.random.random() < load:
                    if has[j]:
                        superseded += 1
                    has[j] = True
                    arrived[j] = s
        j = s % n
        if has[j]:
            delays[got] = s + 1 - arrived[j]
            got += 1
            if saturated:
                arrived[j] = s + 1
            else:
                has[j] = False
    return got, superseded, delays[:got]


def simulate(medium: Medium, n: int, load: float | None, *, frames: int = 200_000, seed: int = 0) -> Measured:
    """``n`` stations on ``medium`` at ``load`` (None: saturated) for about ``frames`` frames' airtime."""
    T = medium.airtime_s
    if medium.mac == "slotted_aloha":
        p = medium.p if load is None else load
        got, sent, collided, d = _aloha(n, p, frames, seed)
        return Measured(got / frames, collided / sent if sent else 0.0, d * T, sent, got, 0, frames * T)
    if medium.mac == "csma":
        horizon = frames * (T + medium.difs_s)
        got, sent, collided, sup, t, d = _csma(n, medium.cw, T, medium.slot_s, medium.difs_s,
                                               0.0 if load is None else load, load is None, horizon, seed)
        return Measured(got * T / t, collided / sent if sent else 0.0, d, sent, got, sup, t)
    rounds = max(1, frames // n)
    got, sup, d = _tdma(n, 0.0 if load is None else load, load is None, rounds, seed)
    slot = medium.tdma_slot
    # a frame is sent at the start of its slot: its wait ends with its airtime
    return Measured(got * T / (rounds * n * slot), 0.0, (d - 1) * slot + T, got, got, sup, rounds * n * slot)


def p99(values: np.ndarray) -> float:
    return float(np.percentile(values, 99)) if len(values) else math.nan
