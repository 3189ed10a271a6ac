"""The link model and the fault schedule (docs/guide/faults.md): what happens to every message on every link, in every engine.

- :mod:`etswarm.network.schedule`: the scenario's ``[network]`` and ``[[faults]]``
  resolved into arrays (:class:`~etswarm.network.schedule.Network`), numpy only;
- :mod:`etswarm.network.links`: the per-link state and the compiled kernels the
  batch engine, an agent process and the realtime mode run (send, deliver), and
  the crash policy the batch engine and the plant both apply;
- :mod:`etswarm.network.accounting`: the counters' names and the message
  accounting of ``summary.json``.

Nothing is imported here, so a process that only resolves a scenario does not
load the compiler.
"""
