"""The thesis run as a plain NumPy script, the yardstick of ``bench/first_run.py``.

What a researcher writes from the thesis's listings 3.1-3.3 without etswarm:
stacked vectors, the task matrices J1, J2 and their pseudo-inverses, one Python
loop per step and per agent, the estimation-error trigger (2.69), the run's
arrays saved to an ``.npz``. Robots, graph, gains and λ_M are the thesis
scenario's (docs/getting-started.md), written out here so that the script imports nothing of
etswarm.

    python bench/numpy_script.py [OUT.npz]
"""

import sys

import numpy as np

N, n, dt, T = 4, 2, 1e-3, 12.0
K = round(T / dt)
ko, k1, k2 = 3.0, 1.0, 1.0
sigma, delta_bar, epsilon, lambda_m = 0.5, 1.0, 0.3, -0.8176351381425415
x0 = np.array([[0.0, 0.0], [0.5, 1.2], [1.0, 0.5], [0.6, 0.7]])
offsets = np.array([[-0.75, -0.75], [0.75, -0.75], [0.75, 0.75], [-0.75, 0.75]])
p0, pf, tf = np.array([0.0, 0.0]), np.array([10.0, 8.0]), 10.0
A = np.zeros((N, N))
for i in range(N):
    A[i, (i - 1) % N] = 1.0  # robot i hears robot i-1


def main(out="numpy_script.npz"):
    I = np.eye(n)
    J1 = np.kron(np.ones((1, N)) / N, I)
    D = np.zeros((N - 1, N))
    for r in range(N - 1):
        D[r, r], D[r, r + 1] = -1.0, 1.0
    J2 = np.kron(D, I)
    J1p, J2p = np.linalg.pinv(J1), np.linalg.pinv(J2)
    s2d = J2 @ offsets.reshape(-1)
    Sel = [np.kron(np.diag(np.eye(N)[i]), I) for i in range(N)]

    x = x0.reshape(-1).copy()
    xh = np.zeros((N, N * n))
    last = xh.copy()  # each agent's last broadcast; the receivers hold it
    xs = np.zeros((K + 1, N, n))
    est = np.zeros((K + 1, N))
    cen = np.zeros(K + 1)
    form = np.zeros(K + 1)
    fired = np.zeros((K + 1, N), dtype=bool)
    for k in range(K + 1):
        t = k * dt
        for i in range(N):
            if np.linalg.norm(last[i] - xh[i]) >= sigma * delta_bar / N**2 * np.exp((lambda_m + epsilon) * t) \
                    and np.any(last[i] != xh[i]):
                last[i] = xh[i].copy()
                fired[k, i] = True
        tau = min(t / tf, 1.0)
        s1d = p0 + (pf - p0) * (3 * tau**2 - 2 * tau**3)
        ds1d = (pf - p0) * (6 * tau - 6 * tau**2) / tf if t < tf else np.zeros(n)
        xs[k] = x.reshape(N, n)
        est[k] = [np.linalg.norm(x - xh[i]) for i in range(N)]
        cen[k] = np.linalg.norm(s1d - J1 @ x)
        form[k] = np.linalg.norm(s2d - J2 @ x)
        if k == K:
            break
        u = np.zeros(N * n)
        new = xh.copy()
        for i in range(N):
            uhat = J1p @ (ds1d + k1 * (s1d - J1 @ xh[i])) + J2p @ (k2 * (s2d - J2 @ xh[i]))
            consensus = sum(A[i, j] * (last[j] - xh[i]) for j in range(N))
            new[i] = xh[i] + dt * (ko * consensus + ko * Sel[i] @ (x - xh[i]) + uhat)
            u[i * n:(i + 1) * n] = uhat[i * n:(i + 1) * n]
        xh = new
        x = x + dt * u
    np.savez(out, x=xs, estimation_error=est, centroid_error=cen, formation_error=form, fired=fired)
    print(f"{out}: {int(fired.sum())} broadcasts, final estimation error {est[-1].max():.3g} m")


if __name__ == "__main__":
    main(*sys.argv[1:])
