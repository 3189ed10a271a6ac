"""The experiment the thesis argues for: the thesis scenario on one shared radio channel over a sweep of
bitrates, for every trigger kind and for N = 4, 16 (and 64 with --big) robots on a ring.

For each point: final estimation and tracking errors, the delivered fraction of the broadcasts, the frames
that collided, the channel's busy fraction, and whether the run converged (every final controlled error under
the scenario's tolerance, 1 cm); then the lowest bitrate at which each trigger still converges. It also times
one shared-channel thesis run against the link-model run (engine time). Writes the table as CSV and the figure
(default docs/img/shared-channel.png).

Prints figures; asserts nothing.

    python bench/shared_channel.py [--mac csma] [--big] [--out docs/img/shared-channel.png]
"""

import argparse
import csv
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import ROOT, ring_team_overrides  # noqa: E402

import etswarm  # noqa: E402

TRIGGERS = ("always", "periodic", "estimation_error", "lyapunov")
BITRATES = (0.25e6, 0.5e6, 1e6, 2e6, 4e6, 8e6, 24e6)


def _point(n, trigger, bitrate, mac):
    overrides = [] if n == 4 else ring_team_overrides(n)
    run = etswarm.simulate(etswarm.load("thesis", trigger=trigger, overrides=overrides,
                                        **{"channel.kind": "shared", "channel.mac": mac,
                                           "channel.bitrate_bps": bitrate}))
    s, acc = run.summary, run.summary["network"]["totals"]
    return {"robots": n, "trigger": trigger, "mac": mac, "bitrate_mbps": bitrate / 1e6,
            "frame_airtime_ms": 1e3 * s["channel"]["frame_airtime_s"],
            "broadcasts": s["broadcasts_total"], "delivered_fraction": acc["delivered"] / max(1, acc["sent"]),
            "collided_fraction": s["channel"]["collision_fraction"], "busy_fraction": s["channel"]["busy_fraction"],
            "estimation_error_m": float(run.estimation_error[-1].max()), "centroid_error_m": float(run.centroid_error[-1]),
            "formation_error_m": float(run.formation_error[-1]), "converged": s["converged"]}


def _cost(mac):
    """Engine time of the thesis run on the link model and on a shared channel (median of 5)."""
    links = statistics.median(etswarm.simulate("thesis").summary["wall_time_s"] for _ in range(5))
    shared = {}
    for bitrate in (1e6, 24e6):
        shared[bitrate] = statistics.median(
            etswarm.simulate("thesis", **{"channel.kind": "shared", "channel.mac": mac,
                                          "channel.bitrate_bps": bitrate}).summary["wall_time_s"] for _ in range(5))
    return links, shared


def _figure(rows, path, sizes):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.6 * len(sizes)), layout="constrained")
    axes = fig.subplots(len(sizes), 3, squeeze=False)
    colours = {"always": "tab:gray", "periodic": "tab:purple", "estimation_error": "tab:blue",
               "lyapunov": "tab:orange"}
    for r, n in enumerate(sizes):
        for trigger in TRIGGERS:
            pts = [row for row in rows if row["robots"] == n and row["trigger"] == trigger]
            if not pts:
                continue
            b = [p["bitrate_mbps"] for p in pts]
            kw = {"color": colours[trigger], "marker": "o", "ms": 3, "label": trigger}
            axes[r, 0].loglog(b, [max(p["estimation_error_m"], 1e-7) for p in pts], **kw)
            axes[r, 1].semilogx(b, [p["delivered_fraction"] for p in pts], **kw)
            axes[r, 2].semilogx(b, [p["busy_fraction"] for p in pts], **kw)
            axes[r, 2].semilogx(b, [p["collided_fraction"] for p in pts], ls=":", color=colours[trigger])
        axes[r, 0].axhline(0.01, color="k", lw=0.8, ls="--")
        axes[r, 0].set_ylabel(f"N = {n}\nfinal max estimation error [m]")
        axes[r, 1].set_ylabel("broadcasts delivered (fraction)")
        axes[r, 2].set_ylabel("busy (solid), collided (dotted)")
        for ax in axes[r]:
            ax.set_xlabel("bitrate [Mbit/s]")
            ax.grid(True, which="both", alpha=0.3)
        axes[r, 1].set_ylim(-0.02, 1.02)
        axes[r, 2].set_ylim(-0.02, 1.02)
    axes[0, 0].legend(fontsize=8, title="trigger", title_fontsize=8)
    fig.suptitle(f"The thesis scenario on one shared channel ({rows[0]['mac']}), 12 s at 1 ms: the dashed line is the "
                 "1 cm tolerance", fontsize=11)
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mac", default="csma", choices=("slotted_aloha", "csma", "tdma"))
    ap.add_argument("--big", action="store_true", help="also N = 64")
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "shared-channel.png"))
    args = ap.parse_args()
    sizes = (4, 16, 64) if args.big else (4, 16)
    links, shared = _cost(args.mac)
    print(f"engine time of the thesis run: links {1e3 * links:.1f} ms; shared {args.mac} "
          + ", ".join(f"{b / 1e6:g} Mbit/s {1e3 * t:.1f} ms ({t / links:.2f} x)" for b, t in shared.items()))
    rows = []
    for n in sizes:
        for trigger in TRIGGERS:
            for bitrate in BITRATES:
                try:
                    rows.append(_point(n, trigger, bitrate, args.mac))
                except etswarm.ScenarioError as exc:  # (the Lyapunov trigger's theoretical mu at N = 64)
                    print(f"N={n:3d} {trigger:17s} not run: {exc}", flush=True)
                    break
                p = rows[-1]
                print(f"N={n:3d} {trigger:17s} {p['bitrate_mbps']:6.2f} Mbit/s  frame {p['frame_airtime_ms']:6.3f} ms  "
                      f"delivered {p['delivered_fraction']:.3f}  collided {p['collided_fraction']:.3f}  "
                      f"busy {p['busy_fraction']:.3f}  est {p['estimation_error_m']:.2e}  "
                      f"cen {p['centroid_error_m']:.2e}  form {p['formation_error_m']:.2e}  "
                      f"{'converged' if p['converged'] else '-'}", flush=True)
    print("\nthe lowest bitrate at which each trigger converges (every final controlled error < 1 cm):")
    for n in sizes:
        for trigger in TRIGGERS:
            ok = [p["bitrate_mbps"] for p in rows if p["robots"] == n and p["trigger"] == trigger and p["converged"]]
            print(f"  N = {n:3d} {trigger:17s} {min(ok):g} Mbit/s" if ok else f"  N = {n:3d} {trigger:17s} none up to "
                  f"{BITRATES[-1] / 1e6:g} Mbit/s")
    out = Path(args.out)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _figure(rows, out, sizes)
    print(f"\nwrote {out} and {out.with_suffix('.csv')}")


if __name__ == "__main__":
    main()
