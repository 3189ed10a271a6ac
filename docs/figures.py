"""Draw the figures of the README and the docs from the library (python docs/figures.py).

Writes docs/img/paths.png (the thesis run's paths, as its run folder draws them) and docs/img/noise-triggers.png:
the broadcast rate of the thesis scenario over time, for the estimation-error and the Lyapunov triggers,
without noise and with measurement noise on each robot's own position.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from etswarm.engine import batch  # noqa: E402
from etswarm import scenario

HERE = Path(__file__).resolve().parent
THESIS = HERE.parent / "config" / "thesis.toml"
WINDOW_S = 0.25


def rate(res):
    """Broadcasts per robot-step [%] in windows of WINDOW_S, at the windows' centres [s]."""
    f = res.fired.mean(axis=1)
    w = int(round(WINDOW_S / res.scenario.dt))
    n = f.size // w
    return (np.arange(n) + 0.5) * w * res.scenario.dt, 100 * f[: n * w].reshape(n, w).mean(axis=1)


def paths():
    """The thesis run's paths figure, drawn by the run folder's own code."""
    import etswarm

    run = etswarm.simulate("thesis")
    out = HERE / "img" / "paths.png"
    run.figure("paths").savefig(out, dpi=110)
    print(out)


def main():
    paths()
    runs = {
        "estimation_error": [("no noise", [], "-"), (r"$\sigma_p$ = 1 cm", ["noise.position_std=0.01"], "--"),
                             (r"$\sigma_p$ = 5 cm", ["noise.position_std=0.05"], ":")],
        "lyapunov": [("no noise", [], "-"), (r"$\sigma_p$ = 1 cm", ["noise.position_std=0.01"], "--"),
                     (r"$\sigma_p$ = 5 cm", ["noise.position_std=0.05"], ":"),
                     (r"$\sigma_p$ = 1 cm, guard off ($\omega_0 = 10^{-12}$)",
                      ["noise.position_std=0.01", "trigger.omega0=1e-12"], "-.")],
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3), sharey=True)
    for ax, (kind, variants) in zip(axes, runs.items()):
        for label, sets, ls in variants:
            res = batch.simulate(scenario.load(THESIS, trigger=kind, overrides=sets))
            t, r = rate(res)
            ax.semilogy(t, np.where(r > 0, r, np.nan), ls=ls, lw=1.3,  # (a window with none: a gap)
                        label=f"{label}: {100 * res.fired[-2000:].mean():.2f} % in the last 2 s")
        ax.set_title(f"trigger {kind}", fontsize=10)
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7.5, loc="lower left")
    axes[0].set_ylabel(f"broadcasts [% of robot-steps, {WINDOW_S:g} s windows]")
    fig.suptitle("Measurement noise and the triggers (thesis scenario, 4 robots, dt = 1 ms)", fontsize=11)
    fig.tight_layout()
    out = HERE / "img" / "noise-triggers.png"
    fig.savefig(out, dpi=130)
    print(out)


if __name__ == "__main__":
    main()
