"""The shared medium inside a run (docs/guide/channel.md, "In a run"): each broadcast is one frame on one medium, with airtime, contention and range.

Between control steps ``t_k = k dt`` and ``t_{k+1}`` the medium runs on its
own clock: a robot whose trigger fired at step k puts its estimate in its
queue (``channel.queue`` frames, sent oldest first; a full queue lets its
oldest waiting frame go for the newer estimate: *superseded*), the MAC
(:data:`etswarm.network.channel.MACS`, the same rules ``etswarm channel``
checks against theory) decides who sends when, and a
frame on air for ``T`` is received by robot i when i is within ``range_m`` of
the sender, i is not sending itself (half duplex) and no other robot within
``range_m`` of i starts a frame in the same (virtual) slot; or, with
``[channel.path_loss]``, when its SINR at i (the received powers of every
frame that starts in the same slot, by log-distance path loss with a
shadowing draw per frame and receiver, over the noise floor) is at least
``sinr_threshold_db``, and it then survives bit errors (BPSK over AWGN,
:func:`packet_error`). A frame whose
airtime ends in ``(t_k, t_{k+1}]`` is delivered at step ``k + 1``: held by
the receiver from that step's sub-step 2, like a message of the link model.
Every frame's fate is counted on each graph link of its sender::

    sent = delivered + collided + out_of_range + corrupted + superseded + dropped + in_flight_at_end

(``dropped`` is zero here: no crash faults on a shared medium yet; ``corrupted`` needs a path-loss model.)
Draws come from counter-based streams, one per robot and purpose (:func:`uniform`: the MAC's, the
shadowing of the frames a robot sends, the bit errors of those it receives), so a run is the same every
time and in every engine.
Carrier sense (CSMA) is global: every robot senses every frame, however far.
Pure computation (numba).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from etswarm.network.channel import Medium

ALOHA, CSMA, TDMA = 0, 1, 2
MAC_CODES = {"slotted_aloha": ALOHA, "csma": CSMA, "tdma": TDMA}

#: Columns of the per-link counters of a shared medium.
SENT, DELIVERED, COLLIDED, OUT_OF_RANGE, SUPERSEDED, CORRUPTED = range(6)
COUNTER_NAMES = ("sent", "delivered", "collided", "out_of_range", "superseded", "corrupted")
OUTCOMES = ("delivered", "collided", "out_of_range", "corrupted", "superseded", "dropped", "in_flight_at_end")

# the medium's float parameters, in the kernel's order: then, with a path-loss model (LOSS > 0), the transmit
# power [dBm], the noise floor [mW], the SINR threshold (linear), the path loss's exponent, reference [dB] and
# distance [m], the shadowing [dB], whether bit errors count (BPSK) and a frame's bits
AIRTIME, DT, P, SLOT, DIFS, TDMA_SLOT, RANGE2, LOSS, TX_DBM, NOISE_MW, THRESHOLD, EXPONENT, REF_DB, REF_M, \
    SHADOW_DB, BPSK, BITS = range(17)
SHADOWING, BIT_ERRORS = 2, 3  # the purposes of the other streams

_GOLDEN = 0x9E3779B97F4A7C15
_MASK = (1 << 64) - 1


def _splitmix(z: int) -> int:
    z = (z + _GOLDEN) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def stream_keys(seed: int, n_robots: int, purpose: int = 1) -> np.ndarray:
    """One key per robot for the medium's draws (``purpose`` keeps them apart from other streams)."""
    return np.array([_splitmix(_splitmix(_splitmix(seed) ^ purpose) ^ j) for j in range(n_robots)], dtype=np.uint64)


@njit(cache=True, error_model="numpy", inline="always")
def uniform(key, n):
    """The ``n``-th draw in [0, 1) of the stream ``key`` (splitmix64 of key + n·φ; 53 bits)."""
    z = key + np.uint64(n + 1) * np.uint64(_GOLDEN)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


class MediumState(NamedTuple):
    """A shared medium's state in a run of N robots, E graph links and K + 1 steps, in the kernel's order."""

    mac: int  # ALOHA, CSMA or TDMA
    fp: np.ndarray  # (7,) float: airtime [s], dt [s], p, slot [s], difs [s], TDMA slot [s], range² [m²] (inf: none)
    cw: int  # CSMA's contention window
    keys: np.ndarray  # (N, 3) uint64: each robot's streams: MAC, shadowing (as a sender), bit errors (as a receiver)
    draws: np.ndarray  # (N, 3) int64: draws taken from each stream
    out_ptr: np.ndarray  # (N + 1,) each robot's out-links ...
    out_links: np.ndarray  # ... (E,) link indices
    link_dst: np.ndarray  # (E,) the receiver of each link
    queue: np.ndarray  # (N, 2) int64: each robot's frames waiting, and the slot of the oldest
    q_val: np.ndarray  # (N, Q, N, n) the waiting frames' estimates [m], a ring of ``channel.queue`` slots
    q_stamp: np.ndarray  # (N, Q) int64: their steps
    counter: np.ndarray  # (N,) int64: CSMA backoff counters
    a_on: np.ndarray  # (N,) bool: a frame on air
    a_end: np.ndarray  # (N,) float: when it ends [s]
    a_val: np.ndarray  # (N, N, n)
    a_stamp: np.ndarray  # (N,) int64
    a_fate: np.ndarray  # (E,) int64: the fate of the frame on air on each link (0 received, or its counter)
    rx_has: np.ndarray  # (E,) bool: a frame received, to deliver at the next step
    rx_val: np.ndarray  # (E, N, n)
    rx_stamp: np.ndarray  # (E,) int64
    clock: np.ndarray  # (4,) float: next slot (index for ALOHA/TDMA, time for CSMA), busy start, busy end, unused
    counters: np.ndarray  # (E, 5) int64, :data:`COUNTER_NAMES`
    tx_frames: np.ndarray  # (N,) int64: frames each robot sent
    busy: np.ndarray  # (K + 1,) float: the fraction of [t_k, t_{k+1}) the medium carried a frame
    started: np.ndarray  # (K + 1,) int64: frames started in [t_k, t_{k+1})
    collided: np.ndarray  # (K + 1,) int64: of those, frames lost to a collision at one receiver or more
    tx: np.ndarray  # (N,) bool: scratch, who starts a frame now (an allocation per step would cost more than the rest)
    power: np.ndarray  # (N, N) scratch: with path loss, the received power of each sender at each robot [mW]

    def kernel_args(self) -> tuple:
        return tuple(self)


def state(channel, *, frame_bytes: int, dt: float, n_steps: int, n_robots: int, dims: int, links: np.ndarray,
          seed: int) -> MediumState:
    """A fresh medium for a run: ``channel`` the scenario's ``[channel]``, ``links`` (E, 2) (sender, receiver)."""
    med = Medium.of(channel, frame_bytes)
    airtime, tdma_slot = med.airtime_s, med.tdma_slot
    rng, pl = channel.range_m, channel.path_loss
    fp = np.array([airtime, dt, channel.p, channel.slot_s, channel.difs_s, tdma_slot,
                   math.inf if rng is None else float(rng) ** 2, float(pl is not None), channel.tx_power_dbm,
                   10.0 ** (channel.noise_dbm / 10.0), 10.0 ** (channel.sinr_threshold_db / 10.0),
                   pl.exponent if pl else 0.0, pl.reference_db if pl else 0.0, pl.reference_m if pl else 1.0,
                   pl.shadowing_db if pl else 0.0, float(channel.modulation == "bpsk"), 8.0 * frame_bytes])
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    order = np.argsort(links[:, 0], kind="stable")
    out_ptr = np.zeros(n_robots + 1, dtype=np.int64)
    np.add.at(out_ptr, links[:, 0] + 1, 1)
    out_ptr = np.cumsum(out_ptr)
    e, n, N, Q = len(links), dims, n_robots, int(channel.queue)
    keys = np.stack([stream_keys(seed, N, purpose) for purpose in (1, 1 + SHADOWING, 1 + BIT_ERRORS)], axis=1)
    return MediumState(MAC_CODES[channel.mac], fp, int(channel.cw), keys, np.zeros((N, 3), dtype=np.int64),
                       out_ptr, order.astype(np.int64), links[:, 1].copy(), np.zeros((N, 2), dtype=np.int64),
                       np.zeros((N, Q, N, n)), np.full((N, Q), -1, dtype=np.int64), np.zeros(N, dtype=np.int64),
                       np.zeros(N, dtype=np.bool_), np.zeros(N), np.zeros((N, N, n)), np.full(N, -1, dtype=np.int64),
                       np.zeros(e, dtype=np.int64), np.zeros(e, dtype=np.bool_), np.zeros((e, N, n)),
                       np.full(e, -1, dtype=np.int64), np.zeros(4), np.zeros((e, len(COUNTER_NAMES)), dtype=np.int64),
                       np.zeros(N, dtype=np.int64), np.zeros(n_steps + 1), np.zeros(n_steps + 1, dtype=np.int64),
                       np.zeros(n_steps + 1, dtype=np.int64), np.zeros(N, dtype=np.bool_), np.zeros((N, N)))


@njit(cache=True, error_model="numpy", inline="always")
def _backoff(j, cw, keys, draws, counter):
    """CSMA: robot ``j``'s next frame draws its backoff, uniform in [0, cw − 1]."""
    counter[j] = int(uniform(keys[j, 0], draws[j, 0]) * cw)
    draws[j, 0] += 1
    if counter[j] >= cw:
        counter[j] = cw - 1


@njit(cache=True, error_model="numpy", inline="always")
def enqueue(j, k, value, mac, cw, keys, draws, out_ptr, out_links, queue, q_val, q_stamp, counter, counters):
    """Robot ``j``'s trigger fired at step ``k``: its estimate ``value`` (N, n) waits for the medium at the end of
    its queue; a full queue lets its oldest waiting frame go (superseded). A CSMA robot that had nothing waiting
    draws its backoff."""
    slots = q_stamp.shape[1]
    waiting = queue[j, 0]
    for q in range(out_ptr[j], out_ptr[j + 1]):
        e = out_links[q]
        counters[e, SENT] += 1
        if waiting == slots:
            counters[e, SUPERSEDED] += 1
    if waiting == 0 and mac == CSMA:
        _backoff(j, cw, keys, draws, counter)
    if waiting == slots:  # (one slot: the newer estimate replaces the waiting one, whose backoff goes on)
        queue[j, 1] = (queue[j, 1] + 1) % slots
        waiting -= 1
    s = (queue[j, 1] + waiting) % slots
    q_stamp[j, s] = k
    for r in range(value.shape[0]):
        for d in range(value.shape[1]):
            q_val[j, s, r, d] = value[r, d]
    queue[j, 0] = waiting + 1


@njit(cache=True, error_model="numpy", inline="always")
def deliver(k, held, held_stamp, rx_has, rx_val, rx_stamp, counters):
    """Sub-step 2 on a shared medium: the frames received by ``t_k`` are held by their receivers."""
    for e in range(rx_has.shape[0]):
        if rx_has[e]:
            rx_has[e] = False
            counters[e, DELIVERED] += 1
            if rx_stamp[e] > held_stamp[e]:
                held_stamp[e] = rx_stamp[e]
                for r in range(held.shape[1]):
                    for d in range(held.shape[2]):
                        held[e, r, d] = rx_val[e, r, d]


@njit(cache=True, error_model="numpy", inline="always")
def _near(x, a, b, range2):
    s = 0.0
    for d in range(x.shape[1]):
        g = x[a, d] - x[b, d]
        s += g * g
    return s <= range2


@njit(cache=True, error_model="numpy", inline="always")
def _normal(key, n):
    """The ``n``-th and ``n+1``-th draws of stream ``key`` as one standard normal (Box-Muller)."""
    u1 = uniform(key, n)
    u2 = uniform(key, n + 1)
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True, error_model="numpy")
def packet_error(sinr, bits):
    """A frame of ``bits`` bits at ``sinr`` (linear) with BPSK over AWGN, the bitrate being the bandwidth (so
    Eb/N0 = SINR): bit error rate ``Q(√(2 SINR)) = erfc(√SINR) / 2``, packet error rate
    ``1 − (1 − BER)^bits`` (independent bit errors, no coding)."""
    ber = 0.5 * math.erfc(math.sqrt(sinr))
    if ber >= 0.5:
        return 1.0
    return -math.expm1(bits * math.log1p(-ber))


@njit(cache=True, error_model="numpy", inline="always")
def _powers(tx, x, fp, keys, draws, power):
    """With path loss: ``power[m, i]``, the power of sender m at robot i [mW], a shadowing draw each."""
    n = tx.shape[0]
    for m in range(n):
        if not tx[m]:
            continue
        for i in range(n):
            if i == m:
                continue
            s = 0.0
            for d in range(x.shape[1]):
                g = x[m, d] - x[i, d]
                s += g * g
            dist = math.sqrt(s)
            if dist < fp[REF_M]:
                dist = fp[REF_M]  # (no gain nearer than the reference distance)
            loss = fp[REF_DB] + 10.0 * fp[EXPONENT] * math.log10(dist / fp[REF_M])
            if fp[SHADOW_DB] > 0:
                loss += fp[SHADOW_DB] * _normal(keys[m, 1], draws[m, 1])
                draws[m, 1] += 2
            power[m, i] = 10.0 ** ((fp[TX_DBM] - loss) / 10.0)


@njit(cache=True, error_model="numpy", inline="always")
def _start(t, k, tx, x, mac, fp, cw, keys, draws, power, out_ptr, out_links, link_dst, queue, q_val, q_stamp, counter,
           a_on, a_end, a_val, a_stamp, a_fate, tx_frames, clock, busy, started, collided):
    """The robots flagged in ``tx`` start their waiting frames at ``t``: each frame's fate on each out-link."""
    n = tx.shape[0]
    range2 = fp[RANGE2]
    T = fp[AIRTIME]
    loss_model = fp[LOSS] > 0
    if loss_model:
        _powers(tx, x, fp, keys, draws, power)
    any_tx = False
    for j in range(n):
        if not tx[j]:
            continue
        any_tx = True
        lost = False
        for q in range(out_ptr[j], out_ptr[j + 1]):
            e = out_links[q]
            i = link_dst[e]
            fate = 0  # received
            if tx[i]:
                fate = COLLIDED  # half duplex: a robot that sends does not hear
            elif loss_model:
                noise = fp[NOISE_MW]
                if power[j, i] < fp[THRESHOLD] * noise:
                    fate = OUT_OF_RANGE  # too weak even alone
                else:
                    interference = 0.0
                    for m in range(n):
                        if tx[m] and m != j and m != i:
                            interference += power[m, i]
                    sinr = power[j, i] / (noise + interference)
                    if sinr < fp[THRESHOLD]:
                        fate = COLLIDED
                    elif fp[BPSK] > 0:
                        u = uniform(keys[i, 2], draws[i, 2])
                        draws[i, 2] += 1
                        if u < packet_error(sinr, fp[BITS]):
                            fate = CORRUPTED
            elif not _near(x, j, i, range2):
                fate = OUT_OF_RANGE
            else:
                for m in range(n):
                    if tx[m] and m != j and _near(x, m, i, range2):
                        fate = COLLIDED
                        break
            if fate == COLLIDED:
                lost = True
            a_fate[e] = fate
        h = queue[j, 1]  # the oldest waiting frame goes on air
        a_on[j] = True
        a_end[j] = t + T
        a_stamp[j] = q_stamp[j, h]
        for r in range(q_val.shape[2]):
            for d in range(q_val.shape[3]):
                a_val[j, r, d] = q_val[j, h, r, d]
        queue[j, 1] = (h + 1) % q_stamp.shape[1]
        queue[j, 0] -= 1
        if queue[j, 0] > 0 and mac == CSMA:  # the next frame waiting draws its backoff now
            _backoff(j, cw, keys, draws, counter)
        tx_frames[j] += 1
        started[k] += 1
        if lost:
            collided[k] += 1
    if any_tx:  # the medium is busy over [t, t + T): the part in this step now, the rest in the next ones
        clock[1], clock[2] = t, t + T
        _busy(k, clock, busy, fp)


@njit(cache=True, error_model="numpy", inline="always")
def _busy(k, clock, busy, fp):
    """Add the part of the last busy period [clock[1], clock[2]) inside step k's window to ``busy[k]``, and keep
    what lies beyond it."""
    dt = fp[DT]
    w0, w1 = k * dt, (k + 1) * dt
    a = clock[1] if clock[1] > w0 else w0
    b = clock[2] if clock[2] < w1 else w1
    if b > a:
        busy[k] += (b - a) / dt
    clock[1] = w1 if clock[2] > w1 else clock[2]


@njit(cache=True, error_model="numpy", inline="always")
def _finish(t_end, n, out_ptr, out_links, a_on, a_end, a_val, a_stamp, a_fate, rx_has, rx_val, rx_stamp, counters):
    """Frames whose airtime ends by ``t_end``: received ones wait to be delivered at the next step."""
    for j in range(n):
        if a_on[j] and a_end[j] <= t_end:
            a_on[j] = False
            for q in range(out_ptr[j], out_ptr[j + 1]):
                e = out_links[q]
                if a_fate[e] == 0:
                    if rx_has[e]:
                        counters[e, DELIVERED] += 1  # (two frames of one sender in one step: both delivered, the
                        #                              newer held)
                    rx_has[e] = True
                    rx_stamp[e] = a_stamp[j]
                    for r in range(a_val.shape[1]):
                        for d in range(a_val.shape[2]):
                            rx_val[e, r, d] = a_val[j, r, d]
                else:
                    counters[e, a_fate[e]] += 1


@njit(cache=True, error_model="numpy", inline="always")
def advance(k, x, mac, fp, cw, keys, draws, out_ptr, out_links, link_dst, queue, q_val, q_stamp, counter, a_on,
            a_end, a_val, a_stamp, a_fate, rx_has, rx_val, rx_stamp, clock, counters, tx_frames, busy, started,
            collided, tx, power):
    """The medium over ``[t_k, t_{k+1})`` with the robots at ``x`` (N, n) [m]: frames start by the MAC's rule,
    those that end by ``t_{k+1}`` are received (or not) for delivery at step ``k + 1``."""
    n = queue.shape[0]
    dt = fp[DT]
    t_end = (k + 1) * dt
    T = fp[AIRTIME]
    if k < busy.shape[0]:
        _busy(k, clock, busy, fp)
    _finish(t_end, n, out_ptr, out_links, a_on, a_end, a_val, a_stamp, a_fate, rx_has, rx_val,
            rx_stamp, counters)
    if mac == CSMA:
        t = clock[0]
        while t < t_end:
            waiting = False
            k_tx = 0
            for j in range(n):
                tx[j] = False
                if queue[j, 0] > 0 and not a_on[j]:
                    waiting = True
                    if counter[j] == 0:
                        tx[j] = True
                        k_tx += 1
            if not waiting:  # idle slots pass until the step ends: nobody counts down
                slots = math.ceil((t_end - t) / fp[SLOT])
                t += slots * fp[SLOT]
                break
            if k_tx == 0:
                for j in range(n):
                    if queue[j, 0] > 0 and not a_on[j] and counter[j] > 0:
                        counter[j] -= 1
                t += fp[SLOT]
            else:
                for j in range(n):
                    if queue[j, 0] > 0 and not a_on[j] and not tx[j] and counter[j] > 0:
                        counter[j] -= 1
                _start(t, k, tx, x, mac, fp, cw, keys, draws, power, out_ptr, out_links, link_dst, queue, q_val,
                       q_stamp, counter, a_on, a_end, a_val, a_stamp, a_fate, tx_frames, clock, busy, started,
                       collided)
                _finish(t_end, n, out_ptr, out_links, a_on, a_end, a_val, a_stamp, a_fate, rx_has, rx_val, rx_stamp,
                        counters)
                t += T + fp[DIFS]
        clock[0] = t
        return
    width = T if mac == ALOHA else fp[TDMA_SLOT]
    s = int(clock[0])
    while s * width < t_end:
        t = s * width
        k_tx = 0
        for j in range(n):
            tx[j] = False
        if mac == ALOHA:
            for j in range(n):
                if queue[j, 0] > 0 and not a_on[j]:
                    u = uniform(keys[j, 0], draws[j, 0])
                    draws[j, 0] += 1
                    if u < fp[P]:
                        tx[j] = True
                        k_tx += 1
        else:
            j = s % n
            if queue[j, 0] > 0 and not a_on[j]:
                tx[j] = True
                k_tx = 1
        if k_tx > 0:
            _start(t, k, tx, x, mac, fp, cw, keys, draws, power, out_ptr, out_links, link_dst, queue, q_val, q_stamp,
                   counter, a_on, a_end, a_val, a_stamp, a_fate, tx_frames, clock, busy, started, collided)
            _finish(t_end, n, out_ptr, out_links, a_on, a_end, a_val, a_stamp, a_fate, rx_has, rx_val, rx_stamp,
                    counters)
        s += 1
    clock[0] = s


def in_flight(st: MediumState) -> np.ndarray:
    """Frames of each link not yet at their end when the run ended (E,): waiting, on air, or received and not yet
    delivered."""
    e = len(st.link_dst)
    out = np.zeros(e, dtype=np.int64)
    for j in range(len(st.queue)):
        for q in range(st.out_ptr[j], st.out_ptr[j + 1]):
            link = st.out_links[q]
            out[link] += int(st.queue[j, 0]) + int(st.a_on[j])
    out += st.rx_has.astype(np.int64)
    return out


def accounting(st: MediumState, links) -> dict:
    """The medium's per-link accounting (robots 1..N, ``"j->i"``) with totals: every frame's fate."""
    flight = in_flight(st)
    per_link = {}
    for e, (j, i) in enumerate(np.asarray(links)):
        row = {name: int(st.counters[e, c]) for c, name in enumerate(COUNTER_NAMES)}
        row.update(dropped=0, in_flight_at_end=int(flight[e]))
        per_link[f"{int(j) + 1}->{int(i) + 1}"] = row
    names = ("sent",) + OUTCOMES
    totals = {name: int(sum(r[name] for r in per_link.values())) for name in names}
    return {"links": per_link, "totals": totals}


def unaccounted(row: dict) -> int:
    """``sent`` minus every outcome of a row: 0 when every frame is counted."""
    return int(row["sent"]) - sum(int(row[name]) for name in OUTCOMES)


def unreachable(links, x0, offsets, range_m: float | None) -> list[tuple[int, int, float, float]]:
    """Graph links (0-based ``(j, i)`` of ``links`` (E, 2)) whose receiver is beyond ``range_m`` [m] of the
    sender at the start (``x0`` (N, n)) or once the team holds its formation (``offsets`` (N, n)): ``(j, i,
    distance at the start, distance in formation)`` for each."""
    if range_m is None:
        return []
    out = []
    for j, i in np.asarray(links, dtype=np.int64).reshape(-1, 2):
        d0 = float(np.linalg.norm(x0[i] - x0[j]))
        df = float(np.linalg.norm(offsets[i] - offsets[j]))
        if d0 > range_m or df > range_m:
            out.append((int(j), int(i), d0, df))
    return out


@njit(cache=True, error_model="numpy")
def plant_step(k, n_steps, fired, stamps, xhat, x, frames, held, held_stamp, mac, fp, cw, keys, draws, out_ptr,
               out_links,
               link_dst, queue, q_val, q_stamp, counter, a_on, a_end, a_val, a_stamp, a_fate, rx_has, rx_val,
               rx_stamp, clock, counters, tx_frames, busy, started, collided, tx, power):
    """Step k of the medium where the robots' agents run elsewhere (the plant's clocks): the frames of the
    robots ``fired`` at k (stamped ``stamps``, the steps their agents broadcast them at: k in lockstep; their
    estimates ``xhat`` (N, N, n)), what the medium delivers at k — each
    link's stamp into ``frames`` (E,), -1 for none — and the medium over ``[t_k, t_{k+1})`` with the robots
    at ``x``. The batch engine's kernel does the same calls in the same order."""
    for i in range(fired.shape[0]):
        if fired[i]:
            enqueue(i, stamps[i], xhat[i], mac, cw, keys, draws, out_ptr, out_links, queue, q_val, q_stamp, counter,
                    counters)
    for e in range(frames.shape[0]):
        frames[e] = rx_stamp[e] if rx_has[e] else -1
    deliver(k, held, held_stamp, rx_has, rx_val, rx_stamp, counters)
    if k < n_steps:
        advance(k, x, mac, fp, cw, keys, draws, out_ptr, out_links, link_dst, queue, q_val, q_stamp, counter, a_on,
                a_end, a_val, a_stamp, a_fate, rx_has, rx_val, rx_stamp, clock, counters, tx_frames, busy, started,
                collided, tx, power)
