"""Visualisation sinks of etswarm runs (rerun). Kept out of :mod:`etswarm` so the library never imports a viewer."""
