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


def messages(intake, reports, outbox) -> tuple[dict, dict]:
    """``summary.json``'s ``messages`` and ``rejected``."""
    delivered, rejected, est_pub = {}, Counter(intake.rejected), 0
    for meta in intake.finals.values():
        delivered.update(meta.get("delivered", {}))
        est_pub += int(meta.get("estimate_published", 0))
    for robot in range(1, intake.n + 1):  # each agent's own rejections: its final report, else its last status
        counted = intake.finals.get(robot) or intake.statuses.get(robot) or {}
        rejected.update(counted.get("rejected", {}))
        for meta in intake.crash_finals.get(robot, ()):  # and those of its agents that a crash fault ended
            rejected.update(meta.get("rejected", {}))
    return {
        "estimate_published": int(reports.counts.sum()),
        "estimate_published_reported": est_pub,
        "estimate_delivered": dict(sorted(delivered.items())),
        "state_published": outbox.sent,
        "input_published": reports.taken,
    }, dict(rejected)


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
    msgs, rejected = messages(intake, reports, outbox)
    finals = sorted(intake.finals.items())
    startup = {"plant": run.startup_s, **{str(i): m.get("startup_s") for i, m in finals}}
    waits = {str(i): {"ticks": m.get("waited_ticks"), "wait_s": m.get("wait_s")} for i, m in finals}
    cpu = {"plant": run.loop_cpu_s, **{str(i): m.get("cpu_s") for i, m in finals}}
    out = {
        "engine": mode, "mode": mode, "run_id": run_id, "messages": msgs, "rejected": rejected,
        "ticks_per_s": (run.scn.steps / run.loop_s) if run.loop_s else None, "startup_s": startup,
        "waited_for_neighbours": waits, "cpu_s": cpu,
    }
    if error:
        out["error"] = error
        out["missing_agents"] = list(missing)
    return out
