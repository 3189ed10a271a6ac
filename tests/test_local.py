"""N LocalAgents stepped in-process with docs/how-it-is-computed.md delivery equal the batch engine bit for bit."""

import numpy as np
import pytest

from etswarm.engine import batch
from etswarm.network import accounting
from etswarm.maths import graph as graphs
from etswarm.maths.analysis import design
from etswarm.engine.local import LocalAgent

from conftest import short_thesis


@pytest.mark.parametrize("kind", ["always", "estimation_error", "lyapunov", "periodic"])
def test_local_agents_equal_the_batch_engine(kind):
    """Step-then-trigger, one sub-step at a time."""
    scn = short_thesis(duration=0.5, trigger=kind)
    dsg = design(scn)
    res = batch.simulate(scn, dsg=dsg)
    agents = [LocalAgent(scn, i, dsg) for i in range(scn.n_robots)]
    x = scn.x0.copy()
    xs, fired = [], []
    for k in range(scn.steps + 1):
        f = [a.trigger(k, x[i]) for i, a in enumerate(agents)]
        for i, a in enumerate(agents):
            for j in a.in_neighbours:
                if f[j]:
                    a.hold(int(j), agents[j].last[0])
        xs.append(x.copy())
        fired.append(f)
        if k == scn.steps:
            break
        u = np.array([a.step(k, x[i]) for i, a in enumerate(agents)])
        x = x + scn.dt * u
    np.testing.assert_array_equal(np.array(fired), res.fired)
    np.testing.assert_array_equal(np.array(xs), res.x)


def _start(scn):
    """The batch run to compare with, one LocalAgent per robot, and step 0's trigger (the runtime's init)."""
    dsg = design(scn)
    res = batch.simulate(scn, dsg=dsg)
    agents = [LocalAgent(scn, i, dsg) for i in range(scn.n_robots)]
    x = scn.x0.copy()
    f = [a.trigger(0, x[i]) for i, a in enumerate(agents)]
    return res, agents, x, f, [x.copy()], [f]


@pytest.mark.parametrize("kind", ["always", "estimation_error", "lyapunov"])
def test_the_fused_tick_equals_the_batch_engine(kind):
    """LocalAgent.tick (compute k, integrate, trigger k+1 in one call), as the agent process runs it."""
    scn = short_thesis(duration=0.5, trigger=kind)
    res, agents, x, f, xs, fired = _start(scn)
    for k in range(scn.steps):
        for i, a in enumerate(agents):
            for j in a.in_neighbours:
                if f[j]:
                    a.hold(int(j), agents[j].last[0])
        out = [a.tick(k, x[i]) for i, a in enumerate(agents)]
        x = x + scn.dt * np.array([u for u, _ in out])
        f = [fi for _, fi in out]
        xs.append(x.copy())
        fired.append(f)
    np.testing.assert_array_equal(np.array(fired), res.fired)
    np.testing.assert_array_equal(np.array(xs), res.x)


@pytest.mark.parametrize("net", [[], ["network.loss=0.3", "network.delay_steps=4", "network.jitter_steps=3",
                                      'faults=[{kind = "cut", from = 2, to = 3, start = 0.1, end = 0.2}]']])
def test_agents_applying_the_network_model_on_receipt_equal_the_batch_engine(net):
    """As the agent process runs: every broadcast handed over at once (it may arrive a tick early),
    the link model applied on receipt, delivery at each tick."""
    scn = short_thesis(duration=0.5, set=dict(s.split("=", 1) for s in net)) if net else short_thesis(duration=0.5)
    res, agents, x, f, xs, fired = _start(scn)

    def hand_over(k, f):
        for j, a in enumerate(agents):
            if f[j]:
                for r in agents:
                    if j in r.in_neighbours:
                        r.receive(j, k, a.broadcasts - 1, a.last[0])

    hand_over(0, f)
    for k in range(scn.steps):
        out = [a.tick(k, x[i]) for i, a in enumerate(agents)]  # its sub-step 2 (delivery) included
        x = x + scn.dt * np.array([u for u, _ in out])
        f = [fi for _, fi in out]
        hand_over(k + 1, f)
        xs.append(x.copy())
        fired.append(f)
    for a in agents:
        a.deliver(scn.steps)  # the last step has its delivery too (docs/how-it-is-computed.md)
    np.testing.assert_array_equal(np.array(fired), res.fired)
    np.testing.assert_array_equal(np.array(xs), res.x)
    merged = {}
    for a in agents:
        merged.update(a.link_report())
    assert accounting.merge_accounting([merged], graphs.links(scn.adjacency))["links"] == res.network["links"]
