"""``etswarm launch --plan --hosts K``: the commands that start a run on real machines, one host at a time."""

from __future__ import annotations

import shlex

from etswarm.app import procargs
from etswarm.app.launch.plan import make_plan

class _Placeholders:
    """A deployment on real machines for :func:`deployment_guide`: each host's address as a shell variable."""

    def __init__(self, layout: dict, plant_host: str):
        self.layout, self.plant_host = layout, plant_host

    def var(self, name: str) -> str:
        return "PLANT_HOST" if name == "p" else f"HOST_{name}"

    def host_of(self, robot: int) -> str:
        return next(n for n, robots in self.layout.items() if robot in robots)

    def address(self, who) -> str:
        return "$" + self.var(self.plant_host if who == "plant" else self.host_of(who))

    def prefix(self, who) -> list:
        return []


def deployment_guide(config, scn, hosts_spec, plan_kw: dict, *, insecure: bool = False) -> str:
    """``etswarm launch --plan --hosts K``: for real machines, what to run where (README "Deployment")."""
    from etswarm.app import hosts

    layout, plant_host = hosts.plan_hosts(scn.n_robots, hosts_spec, scn.model.deployment.plant)
    kw = {k: v for k, v in plan_kw.items() if k not in ("rerun_url", "rerun_serve")}
    plan = make_plan(config, out="run", port=procargs.DEFAULT_PORT, credentials=None if insecure else "creds",
                     **kw)
    where = _Placeholders(layout, plant_host)
    plan.deployment = where
    names = [n for n in layout if n != "p"]
    variables = (["PLANT_HOST"] if plant_host == "p" else []) + [where.var(n) for n in names]
    q = shlex.quote
    lines = [f"# etswarm on real machines: {config}, {scn.n_robots} robots on {len(names)} hosts, the plant "
             + ("on a host of its own" if plant_host == "p" else "on host 1") + f"; run id {plan.run_id}",
             "# 0. set each host's address (one every machine can reach), on every machine:",
             *[f"{v}=192.0.2.{i + 1}   # change me" for i, v in enumerate(variables)]]
    if plant_host != "p":
        lines.append("PLANT_HOST=$HOST_1")
    if not insecure:
        lines += ["# 1. on one machine: the run's identities, valid for every host's address",
                  f"etswarm credentials {q(str(config))} --out creds "
                  + " ".join(f"--host ${v}" for v in variables),
                  "# 2. copy to each machine its own folders only (each process refuses a folder holding another's",
                  "#    key): creds/plant/ to the plant's, creds/agent-i/ to agent i's (and the scenario file)"]
    ports = f"{plan.port} (plant), {plan.port + 1}..{plan.port + scn.n_robots} (agent i: {plan.port}+i), "             f"{plan.port + scn.n_robots + 1} (observers)"
    lines += ["# 3. clocks: run chrony or PTP on every machine; realtime latency and information age compare send",
              "#    and receive times of different machines (lockstep needs no common clock)",
              f"# 4. firewall: let TCP in on {ports}",
              "# 5. start the plant first, then the agents, each on its host:"]
    lines.append(f"# on {'the plant host' if plant_host == 'p' else 'host 1'} ($PLANT_HOST):")
    plant = [a for a in plan.plant_cmd()[2:] if a != "--verdict-by-launcher"]  # (no launcher: it says it)
    lines.append(" ".join(q(a) if not a.startswith(("tls/$", "tcp/$")) else a for a in ["python", "-m", *plant]))
    groups = plan.groups
    for n in names:
        lines.append(f"# on host {n} (${where.var(n)}):")
        for g in groups:
            if where.host_of(g[0]) == n:
                lines.append(" ".join(q(a) if not a.startswith(("tls/$", "tcp/$")) and "=tls/$" not in a
                                      and "=tcp/$" not in a else a
                                      for a in ["python", "-m", *plan.group_cmd(g)[2:]]) + " &")
    lines += ["# 6. check the mesh came up: the plant's progress bar starts once every agent is in; an agent",
              "#    that cannot reach the plant says so and exits 2; `ss -tn state established '( sport = :"
              f"{plan.port} )'` on the plant host lists one link per agent"]
    return "\n".join(lines)
