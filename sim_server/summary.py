"""The summary of a distributed run: the plant's records and the agents' final reports, put together.

The link model runs at the receivers, so the run's message accounting is
theirs (merged with what the plant counts as sent to an agent that was gone);
the rest is what the plant saw: messages, rejections, timings and, for a
realtime run, deadlines and latencies.
"""

from __future__ import annotations

from collections import Counter

from etswarm.maths import graph as graphs
from etswarm.network import accounting


#: A sender (a robot, or the plant) is suspect once its messages were rejected at least this often...
SUSPECT_AT_LEAST = 10
#: ... and more often than this per second of the run [1/s] (an honest run rejects nothing).
SUSPECT_PER_S = 1.0


def messages(intake, reports, outbox) -> dict:
    """``summary.json``'s ``messages``."""
    delivered, est_pub = {}, 0
    for meta in intake.finals.values():
        delivered.update(meta.get("delivered", {}))
        est_pub += int(meta.get("estimate_published", 0))
    return {
        "estimate_published": int(reports.counts.sum()),
        "estimate_published_reported": est_pub,
        "estimate_delivered": dict(sorted(delivered.items())),
        "state_published": outbox.sent,
        "input_published": reports.taken,
    }


def rejections(intake) -> dict:
    """Every receiver's rejections by sender and reason: ``{"plant": {"2": {"oversize": 17}}, "3": {"2":
    {...}}}`` (the plant's own, and each agent's from its final report, else its last status, with those of
    its agents that a crash fault ended)."""
    out = {}
    if intake.rejected_from:
        out["plant"] = intake.rejected_by_sender()
    for robot in range(1, intake.n + 1):
        merged: dict = {}
        counted = intake.finals.get(robot) or intake.statuses.get(robot) or {}
        for meta in [counted, *intake.crash_finals.get(robot, ())]:
            for sender, reasons in (meta.get("rejected") or {}).items():
                into = merged.setdefault(sender, Counter())
                into.update(reasons)
        if merged:
            out[str(robot)] = {sender: dict(c) for sender, c in sorted(merged.items())}
    return out


def by_sender(by_receiver: dict) -> dict:
    """``{sender: {reason: n}}``: every receiver's rejections of each sender added up."""
    out: dict = {}
    for senders in by_receiver.values():
        for sender, reasons in senders.items():
            out.setdefault(sender, Counter()).update(reasons)
    return {sender: dict(c) for sender, c in sorted(out.items(), key=lambda kv: _order(kv[0]))}


def suspects(by_receiver: dict, seconds: float) -> list:
    """The senders whose messages were rejected beyond the rate an honest run has (:data:`SUSPECT_AT_LEAST`
    and :data:`SUSPECT_PER_S` over ``seconds`` of the run), most rejected first, with who reported them. A
    receiver's counts are its own word: a suspect named by one receiver alone may be that receiver's lie."""
    totals = by_sender(by_receiver)
    out = []
    for sender, reasons in totals.items():
        n = sum(reasons.values())
        if n >= SUSPECT_AT_LEAST and n > SUSPECT_PER_S * seconds:
            out.append({"sender": sender, "rejected": n, "reasons": reasons,
                        "reported_by": sorted((r for r, ss in by_receiver.items() if sender in ss), key=_order)})
    return sorted(out, key=lambda s: -s["rejected"])


def received(intake) -> dict:
    """Every message each receiver took, by sender and kind (hellos too): ``{"plant": {"1": {"input": ...}},
    "2": {"1": {"estimate": ..., "hello": ...}, "plant": {"state": ...}}}``."""
    out = {"plant": intake.receipts()}
    for robot, meta in sorted(intake.finals.items()):
        if meta.get("received"):
            out[str(robot)] = meta["received"]
    return out


def _order(label: str):
    return (0, 0) if label == "plant" else (1, int(label)) if label.isdigit() else (2, label)


def link_summary(scn, intake, recorder, supervisor) -> dict:
    """``summary.json``'s ``network``: the receivers' per-link accounting and the faults as they happened."""
    links = graphs.links(scn.adjacency)
    rows = [m.get("links", {}) for m in intake.finals.values()]
    rows += [m.get("links", {}) for ms in intake.crash_finals.values() for m in ms]
    rows.append(accounting.sent_to_nobody(scn.network, recorder.fired_hist[:recorder.steps_done], links))
    # what each sender broadcast, by its own count (a realtime step may hold several broadcasts of a robot)
    sent = recorder.counts
    out = {**accounting.reconcile(accounting.merge_accounting(rows, links), lambda j, i: sent[j]),
           "faults": accounting.fault_timeline(scn)}
    for f in out["faults"]:
        if f["kind"] == "crash":
            robot = int(f["what"].split()[-1])
            f["crash_detected_step"] = supervisor.crash_seen.get(robot)
            f["rejoined_step"] = supervisor.rejoined.get(robot)
            f["rejoin_wall_s"] = supervisor.rejoin_s.get(robot)
    return out


def extra_fields(*, mode: str, run_id: str, run, intake, reports, outbox, error: str | None = None,
                 missing=()) -> dict:
    """The fields a launched run adds to ``summary.json`` (docs/reference/run-folder.md): mode, messages, timings."""
    msgs = messages(intake, reports, outbox)
    rejected = rejections(intake)
    seconds = run.scn.dt * max(run.step, 1)
    finals = sorted(intake.finals.items())
    startup = {"plant": run.startup_s, **{str(i): m.get("startup_s") for i, m in finals}}
    waits = {str(i): {"ticks": m.get("waited_ticks"), "wait_s": m.get("wait_s")} for i, m in finals}
    cpu = {"plant": run.loop_cpu_s, **{str(i): m.get("cpu_s") for i, m in finals}}
    out = {
        "engine": mode, "mode": mode, "run_id": run_id, "messages": msgs,
        "rejected": by_sender(rejected), "rejected_by_reason": dict(sum(
            (Counter(r) for r in by_sender(rejected).values()), Counter())),
        "rejected_by_receiver": rejected, "suspects": suspects(rejected, seconds), "received": received(intake),
        "ticks_per_s": (run.scn.steps / run.loop_s) if run.loop_s else None, "startup_s": startup,
        "waited_for_neighbours": waits, "cpu_s": cpu,
    }
    if error:
        out["error"] = error
        out["missing_agents"] = list(missing)
    return out
