"""Real hosts on one machine: a run's processes in Linux network namespaces joined by a bridge, and real link faults.

``etswarm launch --hosts K`` (or ``[deployment] hosts``) makes, for one run:

- a bridge ``etswb<tag>`` in the machine's own namespace, with the address
  ``10.77.<slot>.254/24`` (so observers and the launcher reach the hosts);
- per host h (``1..K``, and ``p`` for a plant on a host of its own) a namespace
  ``etsw-<tag>-<h>`` holding ``eth0``, one end of a veth pair whose other end
  ``etsw<tag>r<h>`` is on the bridge, address ``10.77.<slot>.<h>`` (the plant's
  own host: ``.100``), and ``lo`` up;
- optionally a token-bucket rate limit on every host's ``eth0`` (``tc qdisc ...
  tbf``: the host's uplink, shared by everything it sends).

Every name starts with ``etsw``, the prefix this project owns. A state file in
:data:`STATE_DIR` names the launcher's pid and what it made; :func:`cleanup`
removes whatever a launcher that no longer runs left behind (a ``kill -9``),
and every launch with hosts calls it first. Real faults are commands for the
plant to run at its steps (:meth:`Deployment.fault_commands`): ``host_down``
sets a host's ``eth0`` down and up again, ``host_partition`` adds blackhole
routes between the groups' addresses and removes them.

Everything here runs ``ip`` and ``tc`` (root, or ``CAP_NET_ADMIN``); nothing
else of the project needs them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from etswarm.errors import EtswarmError
from etswarm.network import schedule

PREFIX = "etsw"
STATE_DIR = Path(os.environ.get("ETSWARM_HOSTS_DIR", "/run/etswarm-hosts"))
SUBNET = "10.77.{slot}.{host}"
PLANT_OWN = 100  # the address of a plant on a host of its own
BRIDGE_HOST = 254


def can_admin_network() -> bool:
    """Whether this process may make namespaces and links: root, or ``CAP_NET_ADMIN`` (bit 12 of CapEff)."""
    if os.geteuid() == 0:
        return True
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return bool(int(line.split()[1], 16) >> 12 & 1)
    except OSError:
        pass
    return False


def require_admin() -> None:
    """EtswarmError in one line unless :func:`can_admin_network` and ``ip`` is here."""
    if not can_admin_network():
        raise EtswarmError("--hosts makes network namespaces: it needs root or CAP_NET_ADMIN (run it with sudo, "
                           "or without --hosts on loopback)")
    if shutil.which("ip") is None:
        raise EtswarmError("--hosts needs the ip command (iproute2)")


def _ip(*args, check=True, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = (["ip", "netns", "exec", ns] if ns else []) + list(args)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise EtswarmError(f"{' '.join(cmd)}: {proc.stderr.strip() or proc.returncode}")
    return proc


@dataclass
class Host:
    name: str  # "1".."K", or "p" (the plant's own)
    netns: str
    veth: str  # the end on the bridge (the machine's own namespace)
    address: str
    robots: list = field(default_factory=list)  # 1-based robots whose agents run here


@dataclass
class Deployment:
    """The namespaces of one run (:func:`create`); :meth:`remove` takes them all away."""

    tag: str
    slot: int
    bridge: str
    hosts: dict  # name -> Host
    plant_host: str  # the name of the plant's host
    rate: str | None = None
    limit: str | None = None

    @property
    def state_file(self) -> Path:
        return STATE_DIR / f"{self.tag}.json"

    def host_of(self, robot: int) -> Host:
        return next(h for h in self.hosts.values() if robot in h.robots)

    def address(self, who) -> str:
        """The address of ``"plant"`` or of 1-based robot ``who``'s host."""
        return self.hosts[self.plant_host].address if who == "plant" else self.host_of(who).address

    def prefix(self, who) -> list[str]:
        """The command prefix that runs a process on ``who``'s host (``"plant"`` or a robot)."""
        h = self.hosts[self.plant_host] if who == "plant" else self.host_of(who)
        return ["ip", "netns", "exec", h.netns]

    def describe(self) -> dict:
        """``summary.json``'s ``hosts.layout``: which process runs where, at which address."""
        return {"bridge": self.bridge, "subnet": SUBNET.format(slot=self.slot, host="0") + "/24",
                "plant": {"host": self.plant_host, "address": self.address("plant")},
                "hosts": {n: {"netns": h.netns, "address": h.address, "robots": h.robots}
                          for n, h in self.hosts.items()},
                "rate": self.rate, "limit": self.limit}

    def counters(self) -> dict:
        """What each host's link carried so far, from the kernel's counters of its ``eth0`` (bytes, packets,
        drops); a host whose counters cannot be read is left out."""
        out = {}
        for n, h in self.hosts.items():
            proc = _ip("ip", "-s", "-j", "link", "show", "eth0", ns=h.netns, check=False)
            try:
                st = json.loads(proc.stdout)[0]["stats64"]
            except (ValueError, IndexError, KeyError):
                continue
            out[n] = {"tx_bytes": st["tx"]["bytes"], "tx_packets": st["tx"]["packets"],
                      "tx_dropped": st["tx"]["dropped"], "rx_bytes": st["rx"]["bytes"],
                      "rx_packets": st["rx"]["packets"], "rx_dropped": st["rx"]["dropped"]}
            q = _ip("tc", "-s", "-j", "qdisc", "show", "dev", "eth0", ns=h.netns, check=False)
            try:
                tbf = [d for d in json.loads(q.stdout) if d.get("kind") == "tbf"]
            except ValueError:
                tbf = []
            if tbf:
                out[n]["queue_dropped"] = tbf[0].get("drops", 0)
                out[n]["queue_overlimits"] = tbf[0].get("overlimits", 0)
        return out

    def fault_commands(self, faults, dt: float) -> list[dict]:
        """The plant's real faults: for each ``host_down``/``host_partition``, the commands that start it at
        its step and those that end it ``end - start`` seconds of wall time later."""
        out = []
        for f in faults:
            if f.kind == "host_down":
                h = self._host(f.host, "host_down")
                down = [["ip", "netns", "exec", h.netns, "ip", "link", "set", "eth0", "down"]]
                up = [["ip", "netns", "exec", h.netns, "ip", "link", "set", "eth0", "up"]]
                what = f"host {f.host} ({h.address}) down"
            else:
                groups = [[self._host(g, "host_partition") for g in grp] for grp in (f.groups or [])]
                if len(groups) < 2:
                    raise EtswarmError("faults: a host_partition needs two or more groups of hosts")
                down, up = [], []
                for a, ga in enumerate(groups):
                    for b, gb in enumerate(groups):
                        if a == b:
                            continue
                        for ha in ga:
                            for hb in gb:
                                route = ["ip", "netns", "exec", ha.netns, "ip", "route"]
                                down.append(route + ["add", "blackhole", f"{hb.address}/32"])
                                up.append(route + ["del", "blackhole", f"{hb.address}/32"])
                what = "hosts " + " | ".join(",".join(h.name for h in g) for g in groups) + " partitioned"
            out.append({"kind": f.kind, "what": what, "start_step": schedule.step_of(f.start, dt),
                        "duration_s": float(f.end - f.start), "down": down, "up": up})
        return out

    def _host(self, n, kind) -> Host:
        key = str(n)
        if key not in self.hosts:
            raise EtswarmError(f"faults: {kind} of host {n}: the run's hosts are {', '.join(self.hosts)}")
        return self.hosts[key]

    def remove(self) -> None:
        """Delete every namespace and link of this run (a namespace takes its veth end with it), then the state
        file. Safe to call twice."""
        for h in self.hosts.values():
            _ip("ip", "netns", "delete", h.netns, check=False)
            _ip("ip", "link", "delete", h.veth, check=False)
        _ip("ip", "link", "delete", self.bridge, check=False)
        self.state_file.unlink(missing_ok=True)


def plan_hosts(n_robots: int, hosts, plant: str = "own") -> tuple[dict, str]:
    """``{host name: [robots]}`` and the plant's host for ``hosts`` (a count K, robots dealt out in order, or
    explicit groups of 1-based robots) and ``plant`` ("own": a host of its own, "host1": with host 1)."""
    if isinstance(hosts, int):
        if not 1 <= hosts <= n_robots:
            raise EtswarmError(f"--hosts {hosts}: between 1 and the number of robots ({n_robots})")
        groups = [list(range(h + 1, n_robots + 1, hosts)) for h in range(hosts)]
    else:
        groups = [list(g) for g in hosts]
        flat = [r for g in groups for r in g]
        if sorted(flat) != list(range(1, n_robots + 1)) or not all(groups):
            raise EtswarmError(f"deployment.hosts: groups must hold every robot 1..{n_robots} exactly once")
    if len(groups) > 99:
        raise EtswarmError(f"deployment.hosts: at most 99 hosts, got {len(groups)}")
    layout = {str(h + 1): g for h, g in enumerate(groups)}
    if plant == "own":
        layout["p"] = []
        return layout, "p"
    if plant != "host1":
        raise EtswarmError(f"deployment.plant: 'own' or 'host1', got {plant!r}")
    return layout, "1"


def _tag(run_id: str) -> str:
    return hashlib.sha1(run_id.encode()).hexdigest()[:6]


def _slot(tag: str) -> int:
    """A /24 of 10.77.0.0/16 no other interface of this machine uses."""
    used = set(re.findall(r"10\.77\.(\d+)\.", _ip("ip", "-o", "addr", "show", check=False).stdout))
    start = int(tag, 16) % 250
    for i in range(250):
        s = (start + i) % 250
        if str(s) not in used:
            return s
    raise EtswarmError("no free 10.77.x.0/24 for the run's hosts (etswarm cleanup removes leftovers)")


def create(run_id: str, n_robots: int, hosts, *, plant: str = "own", rate: str | None = None,
           limit: str | None = None) -> Deployment:
    """Make the namespaces, bridge and links of one run; on any failure remove what was made and raise."""
    require_admin()
    layout, plant_host = plan_hosts(n_robots, hosts, plant)
    cleanup()  # what a killed launcher left
    tag = _tag(run_id)
    slot = _slot(tag)
    dep = Deployment(tag=tag, slot=slot, bridge=f"{PREFIX}b{tag}", hosts={}, plant_host=plant_host, rate=rate,
                     limit=limit)
    for n, robots in layout.items():
        num = PLANT_OWN if n == "p" else int(n)
        dep.hosts[n] = Host(name=n, netns=f"{PREFIX}-{tag}-{n}", veth=f"{PREFIX}{tag}r{n}",
                            address=SUBNET.format(slot=slot, host=num), robots=robots)
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    dep.state_file.write_text(json.dumps({"pid": os.getpid(), "run": run_id, "bridge": dep.bridge,
                                          "netns": [h.netns for h in dep.hosts.values()],
                                          "links": [h.veth for h in dep.hosts.values()]}))
    try:
        _ip("ip", "link", "add", dep.bridge, "type", "bridge")
        _ip("ip", "addr", "add", SUBNET.format(slot=slot, host=BRIDGE_HOST) + "/24", "dev", dep.bridge)
        _ip("ip", "link", "set", dep.bridge, "up")
        for h in dep.hosts.values():
            inner = f"{PREFIX}{tag}n{h.name}"
            _ip("ip", "netns", "add", h.netns)
            _ip("ip", "link", "add", h.veth, "type", "veth", "peer", "name", inner)
            _ip("ip", "link", "set", inner, "netns", h.netns)
            _ip("ip", "link", "set", inner, "name", "eth0", ns=h.netns)
            _ip("ip", "addr", "add", h.address + "/24", "dev", "eth0", ns=h.netns)
            _ip("ip", "link", "set", "eth0", "up", ns=h.netns)
            _ip("ip", "link", "set", "lo", "up", ns=h.netns)
            _ip("ip", "link", "set", h.veth, "master", dep.bridge)
            _ip("ip", "link", "set", h.veth, "up")
            if rate:
                _ip("tc", "qdisc", "add", "dev", "eth0", "root", "tbf", "rate", rate, "burst", "16kb", "limit",
                    limit or "64kb", ns=h.netns)
    except BaseException:
        dep.remove()
        raise
    return dep


def _netns() -> list[str]:
    """The names of this machine's network namespaces (``ip netns list``: ``name (id: N)`` a line)."""
    return [ln.split()[0] for ln in _ip("ip", "netns", "list", check=False).stdout.splitlines() if ln.strip()]


def _links() -> list[str]:
    """The names of this machine's links (``ip -o link show``: ``N: name[@peer]: ...`` a line)."""
    names = (re.match(r"\d+: ([^:@]+)", ln) for ln in _ip("ip", "-o", "link", "show", check=False).stdout.splitlines())
    return [m.group(1) for m in names if m]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def cleanup() -> list[str]:
    """Remove what launchers that no longer run left behind: every namespace and link named with the project's
    prefix that no live launcher's state file claims. Returns what was removed."""
    claimed, removed = set(), []
    if STATE_DIR.is_dir():
        for f in STATE_DIR.glob("*.json"):
            try:
                st = json.loads(f.read_text())
                pid = int(st["pid"])
            except (OSError, ValueError, KeyError, TypeError):
                f.unlink(missing_ok=True)
                continue
            if _alive(pid):
                claimed |= set(st.get("netns", [])) | set(st.get("links", [])) | {st.get("bridge")}
            else:
                f.unlink(missing_ok=True)
    for name in _netns():
        if name.startswith(PREFIX + "-") and name not in claimed:
            _ip("ip", "netns", "delete", name, check=False)
            removed.append(name)
    for name in _links():
        if name.startswith(PREFIX) and name not in claimed:
            _ip("ip", "link", "delete", name, check=False)
            removed.append(name)
    return removed


def leftovers() -> list[str]:
    """Every namespace and link of this machine named with the project's prefix (for tests and ``cleanup``)."""
    return [n for n in _netns() if n.startswith(PREFIX + "-")] + [n for n in _links() if n.startswith(PREFIX)]
