"""Start a distributed run (docs/guide/launch.md): ports, the plan, viewers, supervision of the processes, the whole launch.

Process management only (no math, no transport): :mod:`~etswarm.app.launch.ports` holds a block of loopback
ports, :mod:`~etswarm.app.launch.plan` makes every process's command line, :mod:`~etswarm.app.launch.viewers`
starts rerun viewers, :mod:`~etswarm.app.launch.deployment` writes the commands for real machines,
:mod:`~etswarm.app.launch.supervise` starts and watches the processes, and
:mod:`~etswarm.app.launch.orchestrate` does a whole ``etswarm launch``.
"""

from etswarm.app.launch.orchestrate import LaunchOptions, launch
from etswarm.app.launch.plan import Plan, make_plan, shell_plan
from etswarm.app.launch.ports import PortBlock, pick_ports, port_free, ports_needed
from etswarm.errors import PortTaken
from etswarm.app.launch.supervise import run
from etswarm.app.launch.viewers import EXIT_PORT_TAKEN, VIEWER_URL, record_run, serve_web, spawn_viewer
from etswarm.app.launch.deployment import deployment_guide

__all__ = ["LaunchOptions", "launch", "Plan", "make_plan", "shell_plan", "PortBlock", "PortTaken", "pick_ports",
           "port_free", "ports_needed", "run", "EXIT_PORT_TAKEN", "VIEWER_URL", "record_run", "serve_web",
           "spawn_viewer", "deployment_guide"]
