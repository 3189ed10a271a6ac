"""An independent, deliberately plain implementation of docs/how-it-is-computed.md-§4 for the tests.

Stacked vectors, dense matrices built here with np.kron and np.linalg.pinv,
one Python loop per step. It shares no code with etswarm's engines: only the
validated scenario (plain numbers) and λ_M/μ are taken from etswarm.
"""

import numpy as np


def run(scn, lambda_m, mu, network=False):
    """docs/how-it-is-computed.md step by step; with ``network``, docs/guide/faults.md's delay, jitter, loss and cuts per link, drawn from
    ``default_rng([seed, j, i])`` (one loss draw, then one jitter draw, per broadcast of j)."""
    N, n, dt, K = scn.n_robots, scn.dims, scn.dt, scn.steps
    I = np.eye(n)
    J1 = np.kron(np.ones((1, N)) / N, I)
    D = np.zeros((N - 1, N))
    for k in range(N - 1):
        D[k, k], D[k, k + 1] = -1.0, 1.0
    J2 = np.kron(D, I)
    J1p = np.linalg.pinv(J1)
    J2p = np.linalg.pinv(J2)
    A = scn.adjacency
    f = scn.offsets.reshape(-1)
    s2d = J2 @ f
    p0, pf, tf = scn.path_start, scn.path_goal, scn.path_duration
    Gam = [np.kron(np.eye(N)[:, [i]], I) for i in range(N)]  # (Nn, n)
    Pi = [g @ g.T for g in Gam]
    trig = scn.trigger

    x = scn.x0.reshape(-1).copy()
    xh = [scn.xhat0[i].reshape(-1).copy() for i in range(N)]
    last = [v.copy() for v in xh]
    held = {(i, j): scn.xhat0[j].reshape(-1).copy() for i in range(N) for j in range(N) if A[i, j]}
    held_stamp = {key: -1 for key in held}
    pending = {key: [] for key in held}  # (usable step, stamp, value)
    rngs = {(i, j): np.random.default_rng([scn.seed, j + 1, i + 1]) for (i, j) in held}
    net = scn.network
    link_index = {(int(j), int(i)): e for e, (j, i) in enumerate(net.links)}
    xs, est, cen, form, fired_all = [], [], [], [], []
    for k in range(K + 1):
        t = k * dt
        fired = []
        for i in range(N):
            delta = last[i] - xh[i]
            dn = np.linalg.norm(delta)
            if trig.kind == "always":
                fire = True
            elif trig.kind == "periodic":
                fire = k % trig.period == 0
            elif trig.kind == "estimation_error":
                fire = dn > 0 and dn >= trig.sigma * trig.delta_bar / N**2 * np.exp((lambda_m + trig.epsilon) * t)
            else:
                own = np.linalg.norm(x[i * n:(i + 1) * n] - xh[i][i * n:(i + 1) * n])
                fire = dn > 0 and dn**2 >= max(mu * own**2, trig.omega0 * np.exp(-trig.omega_rate * t))
            fired.append(fire)
            if fire:
                last[i] = xh[i].copy()
        for (i, j) in held:
            if not network:
                if fired[j]:
                    held[(i, j)] = last[j].copy()
                continue
            e = link_index[(j, i)]
            if fired[j]:
                u_loss, u_jit = rngs[(i, j)].random(), rngs[(i, j)].random()
                if not net.blocked[e, k] and not u_loss < net.loss[e]:
                    jit = min(int(u_jit * (net.jitter[e] + 1)), net.jitter[e])
                    pending[(i, j)].append((k + net.delay[e] + jit, k, last[j].copy()))
            arrived = [m for m in pending[(i, j)] if m[0] == k]
            pending[(i, j)] = [m for m in pending[(i, j)] if m[0] != k]
            if arrived:
                _, stamp, value = max(arrived, key=lambda m: m[1])
                if stamp > held_stamp[(i, j)]:
                    held[(i, j)], held_stamp[(i, j)] = value, stamp
        xs.append(x.reshape(N, n).copy())
        est.append([np.linalg.norm(x - xh[i]) for i in range(N)])
        tau = min(t / tf, 1.0)
        s1d = p0 + (pf - p0) * (3 * tau**2 - 2 * tau**3)
        s1dd = (pf - p0) * (6 * tau - 6 * tau**2) / tf if t < tf else np.zeros(n)
        cen.append(np.linalg.norm(s1d - J1 @ x))
        form.append(np.linalg.norm(s2d - J2 @ x))
        fired_all.append(fired)
        if k == K:
            break
        u = np.zeros(N * n)
        rates = []
        for i in range(N):
            uhat = (scn.s1 * (J1p @ (s1dd + scn.k1 * (s1d - J1 @ xh[i])))
                    + scn.s2 * (J2p @ (scn.k2 * (s2d - J2 @ xh[i]))))
            c = sum((held[(i, j)] - xh[i]) for j in range(N) if A[i, j])
            rates.append(scn.ko * (c + Pi[i] @ (x - xh[i])) + uhat)
            u[i * n:(i + 1) * n] = uhat[i * n:(i + 1) * n]
        for i in range(N):
            xh[i] = xh[i] + dt * rates[i]
        x = x + dt * u
    return {
        "x": np.array(xs), "estimation_error": np.array(est), "centroid_error": np.array(cen),
        "formation_error": np.array(form), "fired": np.array(fired_all, dtype=bool),
    }
