"""The link model's counters and the message accounting of ``summary.json`` (docs/guide/faults.md, §8); plain Python.

Per link ``"j->i"`` (robots 1..N): messages ``sent``, ``delivered``, ``lost``,
``cut``, ``stale`` (an older stamp after a newer one), ``dropped`` (to an
agent that was gone) and ``in_flight_at_end`` (sent, and on the way or not
usable yet when the run ended), with mean and max delay in steps, and the
totals. Every message is counted once::

    sent = delivered + lost + cut + stale + dropped + in_flight_at_end
"""

from __future__ import annotations

import numpy as np

#: Columns of the per-link counters (``counters[e, SENT]`` ...), in :data:`COUNTER_NAMES` order.
SENT, DELIVERED, LOST, CUT, STALE, DROPPED = range(6)
COUNTER_NAMES = ("sent", "delivered", "lost", "cut", "stale", "dropped")
N_COUNTERS = len(COUNTER_NAMES)


IN_FLIGHT = "in_flight_at_end"
FIELDS = (*COUNTER_NAMES, IN_FLIGHT)  # what the identity adds up
OUTCOMES = FIELDS[1:]  # where a sent message ends


def link_accounting(links, counters, delay_sum, delay_max, in_flight=None) -> dict:
    """Per-link message accounting (robots 1..N, ``"j->i"``) with totals; ``in_flight`` (E,): messages still
    in flight per link (:func:`etswarm.network.links.in_flight`)."""
    per_link = {}
    for e, (j, i) in enumerate(links):
        row = {name: int(counters[e, c]) for c, name in enumerate(COUNTER_NAMES)}
        row[IN_FLIGHT] = int(in_flight[e]) if in_flight is not None else 0
        row["mean_delay_steps"] = float(delay_sum[e] / row["delivered"]) if row["delivered"] else None
        row["max_delay_steps"] = int(delay_max[e]) if row["delivered"] else None
        per_link[f"{int(j) + 1}->{int(i) + 1}"] = row
    totals = {name: int(sum(r[name] for r in per_link.values())) for name in FIELDS}
    return {"links": per_link, "totals": totals}


def unaccounted(row: dict) -> int:
    """``sent`` minus where the messages of a link's (or the totals') row ended: 0 when every one is counted."""
    return int(row["sent"]) - sum(int(row.get(name, 0)) for name in OUTCOMES)


def reconcile(acc: dict, broadcasts_on) -> dict:
    """A distributed run's accounting (the receivers' rows, merged) against what the senders broadcast:
    ``broadcasts_on(j, i)`` the broadcasts of 0-based robot j while the run went (each on every out-link).
    What a receiver never got (still in the transport when the run ended) is in flight at the end."""
    for name, row in acc["links"].items():
        j, i = (int(x) - 1 for x in name.split("->"))
        missing = int(broadcasts_on(j, i)) - row["sent"]
        if missing > 0:
            row["sent"] += missing
            row[IN_FLIGHT] += missing
    acc["totals"] = {name: int(sum(r[name] for r in acc["links"].values())) for name in FIELDS}
    return acc


def fault_timeline(scn) -> list[dict]:
    """The scheduled faults as ``summary.json`` lists them (steps and seconds)."""
    faults = []
    for kind, what, k0, k1 in (scn.network.faults if scn.network is not None else ()):
        f = {"kind": kind, "what": what, "start_step": k0, "start_s": k0 * scn.dt,
             "end_step": min(k1, scn.steps + 1), "end_s": min(k1, scn.steps + 1) * scn.dt}
        if kind == "crash":
            f["crash_detected_step"] = k0
            f["rejoined_step"] = k1 if k1 <= scn.steps else None
        faults.append(f)
    return faults


def merge_accounting(reports: list, links) -> dict:
    """``link_accounting``'s layout from per-link rows reported by the receivers (lockstep), in link order.

    Several reports of one link (an agent before its crash and its fresh successor, the plant's count of
    what was sent to nobody) are added up; the mean delay is weighted by the deliveries.
    """
    merged: dict = {}
    for report in reports:
        for name, row in report.items():
            m = merged.setdefault(name, {c: 0 for c in FIELDS} | {"delay_total": 0.0, "max_delay_steps": None})
            for c in FIELDS:
                m[c] += int(row.get(c, 0))
            if row.get("delivered"):
                m["delay_total"] += (row.get("mean_delay_steps") or 0.0) * row["delivered"]
                md = row.get("max_delay_steps")
                if md is not None:
                    m["max_delay_steps"] = md if m["max_delay_steps"] is None else max(m["max_delay_steps"], md)
    rows = {}
    for j, i in links:
        name = f"{int(j) + 1}->{int(i) + 1}"
        if name in merged:
            m = merged[name]
            delay = m.pop("delay_total")
            m["mean_delay_steps"] = delay / m["delivered"] if m["delivered"] else None
            m["max_delay_steps"] = m["max_delay_steps"] if m["delivered"] else None
            rows[name] = {c: m[c] for c in (*FIELDS, "mean_delay_steps", "max_delay_steps")}
    totals = {name: int(sum(r[name] for r in rows.values())) for name in FIELDS}
    return {"links": rows, "totals": totals}


def sent_to_nobody(net, fired: np.ndarray, links) -> dict:
    """Per in-link rows for broadcasts sent while the receiver's agent was gone (crash faults): what the
    receivers cannot count themselves. Same rule as :func:`send`: cut first, otherwise dropped."""
    out = {}
    for e, (j, i) in enumerate(links):
        gone = net.down[i] | net.restart[i]
        if not gone.any():
            continue
        n = min(fired.shape[0], gone.size)
        sent = fired[:n, j] & gone[:n]
        cut = int((sent & net.blocked[e, :n]).sum())
        out[f"{int(j) + 1}->{int(i) + 1}"] = {"sent": int(sent.sum()), "cut": cut, "dropped": int(sent.sum()) - cut,
                                              "delivered": 0}
    return out
