"""Design-time analysis of the estimation-error dynamics (thesis §2.2.7-§2.2.9).

Everything in the scheme acts as ``⊗ I_n`` on the spatial dimension, so each
matrix below can be built for ``dims = 1`` (size ``N² × N²``) and its spectrum
read with every multiplicity times n: that is what the engines and ``etswarm
analyze`` do. The builder is the literal block formula of (2.48)-(2.51), so
with ``dims = n`` it gives the thesis's ``N²n × N²n`` matrices themselves.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from etswarm.maths import tasks
from etswarm.errors import AnalysisError
from etswarm.maths.graph import laplacian

logger = logging.getLogger(__name__)

#: Largest reduced size N² for which dense eigen-decompositions are used.
DENSE_LIMIT = 2500
#: Memory a dense analysis may take [bytes]; ``analyze`` refuses above it.
DENSE_MEMORY_LIMIT = 3 * 2**30
#: Largest reduced size N² for which ``etswarm analyze`` decomposes dense matrices (spectra) and the Lyapunov
#: equation (2.73) is solved (its cost grows as N⁶); above it λ_M comes from the sparse eigen-solver and the
#: rest is reported as not computed, with why.
ANALYZE_DENSE_LIMIT = 900
#: Largest team whose robot blocks (:func:`robot_block`) are decomposed dense; ARPACK above.
BLOCK_DENSE_LIMIT = 64


def kc_row(n_robots: int, dims: int, j: int, *, k1: float, k2: float, s1: int, s2: int) -> np.ndarray:
    """``K_{c,j}^T = s1 k1 J1 + s2 k2 J2,j† J2``, shape ``(n, Nn)`` (2.48), 0-based j."""
    j2p = tasks.j2_pinv(n_robots, dims)[j * dims:(j + 1) * dims]
    return s1 * k1 * tasks.j1(n_robots, dims) + s2 * k2 * (j2p @ tasks.j2(n_robots, dims))


def kc_star(n_robots: int, dims: int, *, k1: float, k2: float, s1: int, s2: int, dense: bool = False):
    """``K_c*`` of (2.49)-(2.50), shape ``(N²n, N²n)``: sparse (CSR), or an array if ``dense``.

    Block row i (agent i's error), rows of robot j: ``K_{c,j}^T (^i x̃ - ^j x̃)``.
    """
    nn = n_robots * dims
    rows, cols, vals = [], [], []
    for j in range(n_robots):
        kc = kc_row(n_robots, dims, j, k1=k1, k2=k2, s1=s1, s2=s2)
        r_loc, c_loc = np.nonzero(kc)
        v = kc[r_loc, c_loc]
        for i in range(n_robots):
            if i == j:
                continue
            r = i * nn + j * dims + r_loc
            rows += [r, r]
            cols += [i * nn + c_loc, j * nn + c_loc]
            vals += [v, -v]
    cat = (lambda parts: np.concatenate(parts)) if rows else (lambda parts: np.zeros(0, dtype=int))
    return _assemble(nn * n_robots, cat(rows), cat(cols), cat(vals).astype(float), dense)


def pi_star(n_robots: int, dims: int, *, dense: bool = False):
    """``Π* = diag(Π_1, ..., Π_N)``, ``Π_i = Γ_i Γ_i^T`` (2.34)."""
    nn = n_robots * dims
    idx = np.concatenate([i * nn + i * dims + np.arange(dims) for i in range(n_robots)])
    return _assemble(n_robots * nn, idx, idx, np.ones(idx.size), dense)


def l_star(adjacency, dims: int, *, dense: bool = False):
    """``L* = L ⊗ I_{Nn}`` (2.34)."""
    lap = laplacian(adjacency)
    n_robots = lap.shape[0]
    nn = n_robots * dims
    a, b = np.nonzero(lap)
    eye = np.arange(nn)
    rows = (a[:, None] * nn + eye).ravel()
    cols = (b[:, None] * nn + eye).ravel()
    return _assemble(n_robots * nn, rows, cols, np.repeat(lap[a, b], nn), dense)


def _assemble(size: int, rows, cols, vals, dense: bool):
    """A ``size × size`` matrix from entries at distinct positions: CSR, or (``dense``) an array."""
    if dense:
        m = np.zeros((size, size))
        m[rows, cols] = vals
        return m
    import scipy.sparse as sp

    return sp.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsr()


def error_matrix(adjacency, dims: int, *, ko: float, k1: float, k2: float, s1: int, s2: int, dense: bool = False):
    """``L̃c = -(k_o L* + k_o Π* + K_c*)`` (2.51): sparse, or (``dense``) an array, equal to the sparse one's
    ``toarray()`` bit for bit (the dense form needs no scipy: a small design starts faster)."""
    n_robots = np.asarray(adjacency).shape[0]
    m = -(ko * l_star(adjacency, dims, dense=dense) + ko * pi_star(n_robots, dims, dense=dense)
          + kc_star(n_robots, dims, k1=k1, k2=k2, s1=s1, s2=s2, dense=dense))
    if dense:
        m += 0.0  # -0.0 -> 0.0 where there is no entry, as toarray() gives it
        return m
    return m.tocsr()


def error_operator(adjacency, *, ko: float, k1: float, k2: float, s1: int, s2: int):
    """``L̃c`` of (2.51) at ``dims = 1`` as a matrix-free operator (``N² × N²``, a scipy ``LinearOperator``),
    equal to :func:`error_matrix`'s product: the estimation errors ``E`` (N × N, row i agent i's) go to
    ``-(k_o L E + k_o diag(E) + E K_c^T - 1 d^T)`` with ``d_j = K_{c,j}^T e^j``, where ``K_c = s1 k1 P + s2 k2
    (I - P)``, ``P = 1 1^T / N`` (the rows (2.48): ``J2† J2 = I - P``). A product costs O(N² (deg + 1))
    instead of the sparse matrix's O(N³) entries when ``s1 k1 != s2 k2`` (equal gains split into
    :func:`robot_block` s instead)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator

    lap = sp.csr_matrix(laplacian(adjacency))
    n = lap.shape[0]
    a, b = s1 * k1, s2 * k2

    def matvec(v):
        e = np.asarray(v).reshape(n, n)
        mean = e.mean(axis=1, keepdims=True)  # P e^i
        kc_e = b * e + (a - b) * mean  # row i: K_c e^i
        d = np.diagonal(kc_e)  # d_j = (K_c e^j)_j
        out = ko * (lap @ e) + kc_e - d[None, :]
        out[np.diag_indices(n)] += ko * np.diagonal(e)
        return -out.ravel()

    return LinearOperator((n * n, n * n), matvec=matvec, dtype=float)


def robot_block(adjacency, j: int, *, ko: float, kc: float):
    """The block of ``L̃c`` (2.51) that moves every agent's error of robot j, when ``K_c = kc I`` (``s1 k1 = s2
    k2``: (2.48) with ``J2† J2 = I - 1 1^T / N``): ``M_j = -(k_o L + kc I) + (kc 1 - k_o e_j) e_j^T`` (N × N,
    sparse). Row (i, j) of (2.51) is then ``-k_o (L E)_ij - k_o δ_ij E_jj - kc (E_ij - E_jj)``: column j of
    ``E`` only, so the spectrum of ``L̃c`` is the union of the N blocks' and λ_M the largest of theirs."""
    import scipy.sparse as sp

    n = np.asarray(adjacency).shape[0]
    a0 = -(ko * sp.csr_matrix(laplacian(adjacency)) + kc * sp.identity(n, format="csr"))
    col = np.full(n, kc)
    col[j] -= ko
    return (a0 + sp.csr_matrix((col, (np.arange(n), np.full(n, j))), shape=(n, n))).tocsr()


def block_lambda_max(adjacency, j: int, *, ko: float, kc: float) -> float:
    """``max Re λ`` of :func:`robot_block` ``j``: dense up to N = :data:`BLOCK_DENSE_LIMIT`, else ARPACK on the
    sparse block (its eigenvalues do not cluster the way the N blocks' do in the whole ``N² × N²`` matrix)."""
    import scipy.sparse.linalg

    m = robot_block(adjacency, j, ko=ko, kc=kc)
    if m.shape[0] <= BLOCK_DENSE_LIMIT:
        return float(np.linalg.eigvals(m.toarray()).real.max())
    try:
        vals = scipy.sparse.linalg.eigs(m, k=1, which="LR", return_eigenvectors=False, maxiter=20000, tol=1e-12,
                                        v0=start_vector(m.shape[0]))
    except scipy.sparse.linalg.ArpackNoConvergence as exc:  # pragma: no cover - solver dependent
        raise AnalysisError(f"the sparse eigen-solver did not converge for lambda_M (robot {j + 1}'s block)") from exc
    return float(vals.real.max())


def start_vector(size: int) -> np.ndarray:
    """ARPACK's starting vector, the same every time: its own is random, and λ_M then differs in the last
    digits from run to run (and so every threshold of (2.69), and a borderline broadcast)."""
    return np.random.default_rng(0).uniform(0.5, 1.5, size)


def dense_bytes(n_robots: int) -> int:
    """Memory for a dense reduced (``N² × N²``) eigen-analysis, workspace included [bytes]."""
    return 6 * 8 * n_robots**4


def check_dense_size(n_robots: int, what: str) -> None:
    """Raise :class:`AnalysisError` when a dense reduced analysis would not fit."""
    need = dense_bytes(n_robots)
    if need > DENSE_MEMORY_LIMIT:
        raise AnalysisError(
            f"{what} needs dense {n_robots**2}x{n_robots**2} matrices (about {need / 2**30:.1f} GiB) "
            f"for N = {n_robots}; refusing above {DENSE_MEMORY_LIMIT / 2**30:.0f} GiB"
        )


def lambda_max(adjacency, *, ko: float, k1: float, k2: float, s1: int, s2: int) -> float:
    """``λ_M = max Re λ(L̃c)`` (2.62).

    Dense for ``N² ≤ DENSE_LIMIT``, otherwise ARPACK on the sparse matrix
    (never a dense ``N² × N²`` one).
    """
    n_robots = np.asarray(adjacency).shape[0]
    if n_robots**2 <= DENSE_LIMIT:
        return float(np.linalg.eigvals(error_matrix(adjacency, 1, ko=ko, k1=k1, k2=k2, s1=s1, s2=s2, dense=True))
                     .real.max())
    import scipy.sparse.linalg

    if s1 * k1 == s2 * k2:
        logger.info("lambda_M for N=%d by its %d robot blocks", n_robots, n_robots)
        return max(block_lambda_max(adjacency, j, ko=ko, kc=s2 * k2) for j in range(n_robots))
    m = error_operator(adjacency, ko=ko, k1=k1, k2=k2, s1=s1, s2=s2)

    logger.info("lambda_M for N=%d by sparse eigen-solver", n_robots)
    try:
        vals = scipy.sparse.linalg.eigs(m, k=4, which="LR", return_eigenvectors=False, maxiter=20000, tol=1e-12,
                                        v0=start_vector(m.shape[0]))
    except scipy.sparse.linalg.ArpackNoConvergence as exc:  # pragma: no cover - solver dependent
        raise AnalysisError(f"the sparse eigen-solver did not converge for lambda_M (N = {n_robots})") from exc
    return float(vals.real.max())


def group_eigenvalues(values: np.ndarray, multiplicity: int = 1, tol: float = 1e-6):
    """Group eigenvalues equal within ``tol``: list of ``(value, count)``, ascending real part."""
    vals = sorted(np.asarray(values), key=lambda z: (round(z.real / tol), round(z.imag / tol)))
    groups: list[list] = []
    for v in vals:
        for g in groups:
            if abs(g[0] - v) <= tol * max(1.0, abs(v)):
                g[1] += 1
                break
        else:
            groups.append([v, 1])
    out = []
    for value, count in groups:
        value = complex(round(value.real, 9), round(value.imag, 9))
        out.append((value.real + 0.0 if value.imag == 0 else value, count * multiplicity))
    return sorted(out, key=lambda g: (np.real(g[0]), np.imag(g[0])))


@dataclass(frozen=True)
class Lyapunov:
    """Quantities of the Lyapunov trigger (2.70)-(2.85) with ``Q_c = I``."""

    lambda_PM: float
    lambda_Qm: float
    d: float
    mu: float


def lyapunov_mu(adjacency, *, ko: float, k1: float, k2: float, s1: int, s2: int, sigma: float, d: float | None = None) -> Lyapunov:
    """Theoretical μ (2.85): ``μ = σ/N² (λ_Qm - λ_PM d) / (λ_PM / d)``.

    ``P_c`` solves ``A^T P + P A = -Q_c`` (2.73) for ``A = L̃c / k_o`` (2.70),
    ``Q_c = I`` so ``λ_Qm = 1``; ``d = λ_Qm / (2 λ_PM)`` unless given, and a
    given d must satisfy (2.77).
    """
    import scipy.linalg

    n_robots = np.asarray(adjacency).shape[0]
    if n_robots**2 > ANALYZE_DENSE_LIMIT:
        raise AnalysisError(f"the theoretical mu needs the Lyapunov equation (2.73) on a dense {n_robots**2}x"
                            f"{n_robots**2} matrix for N = {n_robots} (N² > {ANALYZE_DENSE_LIMIT}), not attempted")
    check_dense_size(n_robots, "the theoretical mu (Lyapunov equation)")
    a = error_matrix(adjacency, 1, ko=ko, k1=k1, k2=k2, s1=s1, s2=s2, dense=True) / ko
    q = np.eye(a.shape[0])
    p = scipy.linalg.solve_continuous_lyapunov(a.T, -q)
    p = 0.5 * (p + p.T)
    lam_pm = float(np.linalg.eigvalsh(p).max())
    lam_qm = 1.0
    if d is None:
        d = lam_qm / (2.0 * lam_pm)
    elif not 0 < d < lam_qm / lam_pm:
        raise AnalysisError(f"trigger.d = {d} must satisfy 0 < d < lambda_Qm/lambda_PM = {lam_qm / lam_pm:.6g} (2.77)")
    mu = sigma / n_robots**2 * (lam_qm - lam_pm * d) / (lam_pm / d)
    return Lyapunov(lambda_PM=lam_pm, lambda_Qm=lam_qm, d=float(d), mu=float(mu))


@dataclass(frozen=True)
class Design:
    """Design-time quantities handed to every agent before a run (docs/how-it-is-computed.md)."""

    lambda_M: float
    mu: float | None  # the μ the Lyapunov trigger uses; None for other triggers
    mu_theory: float | None
    lyapunov: Lyapunov | None


def design(scn) -> Design:
    """λ_M, and for the Lyapunov trigger μ, of a scenario; checks λ_M + ε < 0.

    Raises :class:`etswarm.errors.ScenarioError` when the estimation-error
    trigger's ``λ_M + ε`` is not negative.
    """
    from etswarm.errors import ScenarioError

    gains = dict(ko=scn.ko, k1=scn.k1, k2=scn.k2, s1=scn.s1, s2=scn.s2)
    lam = lambda_max(scn.adjacency, **gains)
    trig = scn.trigger
    if trig.kind == "estimation_error" and lam + trig.epsilon >= 0:
        raise ScenarioError(
            f"{scn.source}: trigger.epsilon = {trig.epsilon} gives lambda_M + epsilon = {lam + trig.epsilon:.4g} >= 0 "
            f"(lambda_M = {lam:.6g}); choose epsilon < {-lam:.6g}"
        )
    lyap = None
    mu = None
    if trig.kind == "lyapunov":
        try:
            lyap = lyapunov_mu(scn.adjacency, sigma=trig.sigma, d=trig.d, **gains)
        except AnalysisError as exc:
            if trig.mu == "theory" or trig.d is not None:
                raise ScenarioError(f"{scn.source}: {exc}; give trigger.mu as a number") from None
        mu = lyap.mu if trig.mu == "theory" else float(trig.mu)
    return Design(lambda_M=lam, mu=mu, mu_theory=lyap.mu if lyap else None, lyapunov=lyap)


def report(scn, *, on_line=None) -> dict:
    """The design-time analysis ``etswarm analyze`` prints, as plain data.

    Up to N² = :data:`ANALYZE_DENSE_LIMIT` the reduced (``N² × N²``) matrices are decomposed dense: the
    spectrum of ``-K_c*``, ``λ_M`` and the Lyapunov μ (2.85). Larger teams get ``λ_M`` from the sparse
    eigen-solver; the spectrum and μ are then ``None`` with the reason under ``not_computed`` (give
    ``trigger.mu`` as a number to run the Lyapunov trigger). ``on_line(text)`` is called as each quantity
    is known, so a long analysis shows its progress.
    """
    import time

    from etswarm import resources
    from etswarm.maths.graph import unreachable_pair

    say = on_line or (lambda text: None)
    n_robots, dims = scn.n_robots, scn.dims
    gains = dict(ko=scn.ko, k1=scn.k1, k2=scn.k2, s1=scn.s1, s2=scn.s2)
    size = n_robots**2
    dense = size <= ANALYZE_DENSE_LIMIT
    out = {"name": scn.name, "n_robots": n_robots, "dims": dims, "tasks": scn.tasks_name,
           "reduced_matrix_size": size, "method": "dense" if dense else "sparse", "not_computed": {},
           "spectrum_minus_Kc": None, "lambda_PM": None, "d": None, "mu_theory": None, "mu": None}
    say(f"scenario {scn.name}: N = {n_robots} robots, n = {dims}, tasks {scn.tasks_name}; the reduced "
        f"{size}x{size} matrices (the spatial dimension factored out), {'dense' if dense else 'sparse'}")
    bad = unreachable_pair(scn.adjacency)
    out["strongly_connected"] = bad is None
    out["unreachable"] = None if bad is None else [bad[0] + 1, bad[1] + 1]
    say("strongly connected: " + ("yes" if bad is None else f"NO (no path from robot {bad[0] + 1} to robot {bad[1] + 1})"))
    if dense:
        resources.check(f"the dense analysis of N = {n_robots}", dense_bytes(n_robots))
        t0 = time.perf_counter()
        kc = kc_star(n_robots, 1, k1=scn.k1, k2=scn.k2, s1=scn.s1, s2=scn.s2, dense=True)
        spectrum = group_eigenvalues(np.linalg.eigvals(-kc), multiplicity=dims)
        out["spectrum_minus_Kc"] = [{"value": _jsonable(v), "multiplicity": m} for v, m in spectrum]
        say("spectrum of -Kc* (value x multiplicity): " + ", ".join(
            f"{_num(v)} x{m}" for v, m in spectrum) + f"  ({time.perf_counter() - t0:.1f} s)")
        t0 = time.perf_counter()
        lam = float(np.linalg.eigvals(error_matrix(scn.adjacency, 1, **gains, dense=True)).real.max())
    else:
        why = (f"N² = {size} > {ANALYZE_DENSE_LIMIT}: a dense {size}x{size} eigen-decomposition "
               f"(about {resources.fmt(dense_bytes(n_robots))}) is not attempted")
        out["not_computed"]["spectrum_minus_Kc"] = why
        say(f"spectrum of -Kc*: not computed ({why})")
        resources.check(f"the sparse analysis of N = {n_robots}", sparse_bytes(n_robots))
        t0 = time.perf_counter()
        lam = lambda_max(scn.adjacency, **gains)
    out["lambda_M"] = lam
    out["hurwitz"] = lam < 0
    say(f"L~c Hurwitz: {'yes' if lam < 0 else 'NO'}")
    say(f"lambda_M = max Re eig(L~c) = {lam:.6g}  ({time.perf_counter() - t0:.1f} s, {out['method']})")
    trig = scn.trigger
    if lam < 0 and dense:
        t0 = time.perf_counter()
        lyap = lyapunov_mu(scn.adjacency, sigma=trig.sigma, d=trig.d, **gains)
        out.update(lambda_PM=lyap.lambda_PM, d=lyap.d, mu_theory=lyap.mu,
                   mu=lyap.mu if trig.mu == "theory" else float(trig.mu))
        say(f"Lyapunov trigger (Q_c = I): lambda_PM = {lyap.lambda_PM:.6g}, d = {lyap.d:.6g}, "
            f"mu (theory, 2.85) = {lyap.mu:.6g}, mu used = {out['mu']:.6g}  ({time.perf_counter() - t0:.1f} s)")
    elif lam < 0:
        why = (f"N² = {size} > {ANALYZE_DENSE_LIMIT}: the Lyapunov equation (2.73) on a dense {size}x{size} matrix "
               "is not attempted; give trigger.mu as a number")
        out["not_computed"]["mu_theory"] = why
        out["mu"] = None if trig.mu == "theory" else float(trig.mu)
        say(f"mu (theory, 2.85): not computed ({why})")
    if trig.kind == "estimation_error":
        out["epsilon_ok"] = lam + trig.epsilon < 0
        say("estimation-error trigger: lambda_M + epsilon < 0: " + ("yes" if out["epsilon_ok"] else "NO"))
    out["trigger"] = trigger_statements(trig, scn.dt)
    for line in out["trigger"]["statements"]:
        say(line)
    return out


def trigger_statements(trig, dt: float) -> dict:
    """What the analysis can say about the trigger table ``trig`` (its kind and variants) at step ``dt`` [s]:
    ``{"kind", "check_every", "dynamic", "theta_floor", "statements": [...]}``."""
    from etswarm.maths import trigger as triggers

    kind, h = trig.kind, int(trig.check_every)
    lines = []
    if kind not in triggers.BUILTIN:
        lines.append(f"trigger {kind}: a plug-in: the thesis's analysis says nothing about it (whether the "
                     "estimates converge with it, how often it broadcasts); the quantities above are the "
                     "observer's and the controller's, not the trigger's")
    if h > 1:
        lines.append(f"checked every {h} steps ({h * dt:g} s): an agent broadcasts at most once every "
                     f"{h * dt:g} s; the thesis's bounds ((2.69), (2.86)) hold at the checks only, and between "
                     "two checks the analysis cannot bound how far the estimate drifts from the last broadcast")
    floor = None
    if trig.dynamic is not None:
        dyn = trig.dynamic
        floor = triggers.dynamic_theta_floor(dyn.beta, h * dt)
        if dyn.theta >= floor:
            lines.append(f"dynamic (beta = {dyn.beta:g} 1/s, theta = {dyn.theta:g} >= (e^(beta T) - 1)/beta = "
                         f"{floor:.4g}, T = {h * dt:g} s): eta stays >= 0, so an agent broadcasts only at steps "
                         "where the static trigger would; between broadcasts ||delta_i|| <= level + eta_i/theta")
        else:
            lines.append(f"dynamic (theta = {dyn.theta:g} < (e^(beta T) - 1)/beta = {floor:.4g}): eta can go "
                         "below 0, so an agent may broadcast where the static trigger would not, and no bound "
                         "on ||delta_i|| between broadcasts follows; give theta >= the floor for one")
    return {"kind": kind, "check_every": h, "dynamic": trig.dynamic is not None, "theta_floor": floor,
            "statements": lines}


def sparse_bytes(n_robots: int) -> int:
    """Memory for the sparse reduced ``L̃c`` and its eigen-solver [bytes]: ``K_c*`` has about 2N³ entries."""
    return 3 * 16 * 2 * n_robots**3 + 40 * 8 * n_robots**2


def _num(v):
    return f"{v:.6g}" if isinstance(v, float) else f"{v.real:.6g}{v.imag:+.6g}j"


def _jsonable(v):
    v = complex(v)
    if v.imag == 0:
        return v.real + 0.0
    return [v.real + 0.0, v.imag]
