import numpy as np
import pytest

from etswarm.maths import analysis, graph
from etswarm.errors import AnalysisError

from conftest import short_thesis


def _count(values, target, tol=1e-7):
    return int(np.sum(np.abs(values - target) < tol))


@pytest.mark.parametrize("n_robots,dims,k1,k2", [(3, 2, 1.0, 2.5), (4, 2, 0.7, 1.9), (5, 3, 2.0, 0.5), (6, 1, 1.3, 3.1)])
def test_minus_kc_star_spectrum(n_robots, dims, k1, k2):
    """docs/how-it-is-computed.md / thesis §2.2.7: Nn eigenvalues at 0, (N-1)n at -k1, (N-1)²n at -k2 (full N²n matrix)."""
    m = -analysis.kc_star(n_robots, dims, k1=k1, k2=k2, s1=1, s2=1).toarray()
    assert m.shape == (n_robots**2 * dims,) * 2
    ev = np.linalg.eigvals(m)
    assert _count(ev, 0.0) == n_robots * dims
    assert _count(ev, -k1) == (n_robots - 1) * dims
    assert _count(ev, -k2) == (n_robots - 1) ** 2 * dims


def test_kc_star_block_action_matches_2_48():
    """Block row i, robot j of K_c* x̃* is K_{c,j}^T (^i x̃ - ^j x̃), with K_{c,j}^T = k1 J1 + k2 J2,j† J2."""
    from etswarm.maths import tasks

    n_robots, dims, k1, k2 = 4, 2, 0.8, 1.7
    rng = np.random.default_rng(3)
    xt = rng.normal(size=(n_robots, n_robots * dims))
    got = (analysis.kc_star(n_robots, dims, k1=k1, k2=k2, s1=1, s2=1) @ xt.reshape(-1)).reshape(n_robots, n_robots, dims)
    j1, j2, j2p = tasks.j1(n_robots, dims), tasks.j2(n_robots, dims), np.linalg.pinv(tasks.j2(n_robots, dims))
    for i in range(n_robots):
        for j in range(n_robots):
            kcj = k1 * j1 + k2 * j2p[j * dims:(j + 1) * dims] @ j2
            np.testing.assert_allclose(got[i, j], kcj @ (xt[i] - xt[j]), atol=1e-12)


def test_reduced_matrix_has_the_full_spectrum():
    """The matrices act as ⊗ I_n: the dims = 1 spectrum, each value n times, is the full one."""
    a = graph.ring(4)
    full = np.sort_complex(np.linalg.eigvals(analysis.error_matrix(a, 2, ko=3, k1=1, k2=2, s1=1, s2=1).toarray()))
    red = np.linalg.eigvals(analysis.error_matrix(a, 1, ko=3, k1=1, k2=2, s1=1, s2=1).toarray())
    expect = np.repeat(red, 2)
    np.testing.assert_allclose(np.sort(full.real), np.sort(expect.real), atol=1e-8)
    np.testing.assert_allclose(np.sort(np.abs(full.imag)), np.sort(np.abs(expect.imag)), atol=1e-8)


def _random_strongly_connected(n, rng):
    while True:
        a = (rng.random((n, n)) < 0.3).astype(float)
        np.fill_diagonal(a, 0)
        if graph.is_strongly_connected(a):
            return a


@pytest.mark.parametrize("tasks_on", [(1, 1), (1, 0), (0, 1), (0, 0)])
def test_error_matrix_hurwitz_on_strongly_connected_graphs(tasks_on):
    rng = np.random.default_rng(7)
    for n in (3, 5, 6):
        a = _random_strongly_connected(n, rng)
        lam = analysis.lambda_max(a, ko=2.0, k1=1.0, k2=1.5, s1=tasks_on[0], s2=tasks_on[1])
        assert lam < 0


def test_unreachable_pair_names_a_missing_path():
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)  # a chain 1 -> 2 -> 3
    assert graph.unreachable_pair(a) == (1, 0)  # nothing flows from robot 2 back to robot 1
    assert not graph.is_strongly_connected(a)
    assert graph.is_strongly_connected(graph.ring(5))
    assert graph.unreachable_pair(graph.ring(5)) is None


@pytest.mark.parametrize("tasks_name,expected", [("both", -0.818), ("centroid", -0.542), ("formation", -0.718)])
def test_lambda_m_of_the_thesis_scenario(tasks_name, expected):
    scn = short_thesis(tasks=tasks_name)
    lam = analysis.lambda_max(scn.adjacency, ko=scn.ko, k1=scn.k1, k2=scn.k2, s1=scn.s1, s2=scn.s2)
    assert lam == pytest.approx(expected, abs=5e-4)


def test_sparse_lambda_m_equals_dense(monkeypatch):
    a = graph.ring(12)
    dense = analysis.lambda_max(a, ko=3, k1=1, k2=1, s1=1, s2=1)
    monkeypatch.setattr(analysis, "DENSE_LIMIT", 10)
    sparse = analysis.lambda_max(a, ko=3, k1=1, k2=1, s1=1, s2=1)
    assert sparse == pytest.approx(dense, abs=1e-8)


@pytest.mark.parametrize("gains", [dict(ko=3, k1=1, k2=1, s1=1, s2=1), dict(ko=2, k1=0.8, k2=0.8, s1=1, s2=1),
                                   dict(ko=10, k1=1.7, k2=0.4, s1=0, s2=1), dict(ko=2, k1=0.6, k2=1.9, s1=1, s2=1)])
def test_lambda_m_of_a_large_team_equals_the_whole_matrixs(monkeypatch, gains):
    """Above the dense limit λ_M comes from the robot blocks (K_c = kc I) or the matrix-free operator
    (otherwise); both against the eigenvalues of the literal (2.51) matrix, decomposed whole."""
    rng = np.random.default_rng(4)
    for a in (graph.knn(rng.normal(size=(20, 2)), 2, mutual=False), graph.erdos_renyi(20, 0.2, rng)):
        a, _ = graph.repair(a, np.arange(20.0)[:, None])
        whole = np.linalg.eigvals(analysis.error_matrix(a, 1, dense=True, **gains)).real.max()
        monkeypatch.setattr(analysis, "DENSE_LIMIT", 10)
        assert analysis.lambda_max(a, **gains) == pytest.approx(whole, abs=1e-8)
        monkeypatch.setattr(analysis, "BLOCK_DENSE_LIMIT", 5)  # each block by ARPACK
        assert analysis.lambda_max(a, **gains) == pytest.approx(whole, abs=1e-8)
        monkeypatch.undo()
        v = rng.normal(size=400)
        np.testing.assert_allclose(analysis.error_operator(a, **gains).matvec(v),
                                   analysis.error_matrix(a, 1, **gains) @ v, atol=1e-12)
    blocks = [analysis.robot_block(a, j, ko=3.0, kc=1.0).toarray() for j in range(20)]
    whole = np.linalg.eigvals(analysis.error_matrix(a, 1, ko=3, k1=1, k2=1, s1=1, s2=1, dense=True))
    union = np.concatenate([np.linalg.eigvals(b) for b in blocks])
    assert np.abs(np.sort_complex(np.round(whole, 8)) - np.sort_complex(np.round(union, 8))).max() < 1e-6


@pytest.mark.parametrize("n_robots,dims,tasks_on", [(2, 1, (1, 1)), (4, 2, (1, 1)), (5, 3, (1, 0)), (7, 2, (0, 1))])
def test_dense_matrices_equal_the_sparse_ones_bit_for_bit(n_robots, dims, tasks_on):
    """The dense assembly (no scipy) and the sparse one give the same entries, zeros' signs included."""
    rng = np.random.default_rng(n_robots)
    a = (rng.random((n_robots, n_robots)) < 0.5).astype(float) + graph.ring(n_robots)
    np.fill_diagonal(a, 0)
    a = np.minimum(a, 1.0)
    g = dict(k1=1.3, k2=0.7, s1=tasks_on[0], s2=tasks_on[1])
    pairs = [(analysis.error_matrix(a, dims, ko=2.7, **g), analysis.error_matrix(a, dims, ko=2.7, **g, dense=True)),
             (analysis.kc_star(n_robots, dims, **g), analysis.kc_star(n_robots, dims, **g, dense=True)),
             (analysis.pi_star(n_robots, dims), analysis.pi_star(n_robots, dims, dense=True)),
             (analysis.l_star(a, dims), analysis.l_star(a, dims, dense=True))]
    for sparse, dense in pairs:
        assert isinstance(dense, np.ndarray)
        assert np.array_equal(sparse.toarray(), dense)
        assert np.array_equal(np.signbit(sparse.toarray()), np.signbit(dense))
    # and L* is L ⊗ I_{Nn} (2.34)
    assert np.array_equal(pairs[3][1], np.kron(graph.laplacian(a), np.eye(n_robots * dims)) + 0.0)


def test_a_small_design_needs_no_scipy():
    """λ_M of a small team comes from the dense matrix: no scipy import at a process's start."""
    import subprocess
    import sys

    from conftest import ROOT

    code = ("import sys; from etswarm import scenario; from etswarm.maths import analysis; "
            "d = analysis.design(scenario.load('config/thesis.toml')); "
            "print(d.lambda_M, any(m.startswith('scipy') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    lam, scipy_loaded = out.stdout.split()
    assert scipy_loaded == "False", out.stderr
    scn = short_thesis()
    assert float(lam) == analysis.lambda_max(scn.adjacency, ko=scn.ko, k1=scn.k1, k2=scn.k2, s1=scn.s1, s2=scn.s2)


def test_theoretical_mu_solves_the_lyapunov_equation():
    scn = short_thesis(trigger="lyapunov")
    lyap = analysis.lyapunov_mu(scn.adjacency, ko=scn.ko, k1=scn.k1, k2=scn.k2, s1=1, s2=1, sigma=0.5)
    a = analysis.error_matrix(scn.adjacency, 1, ko=scn.ko, k1=1, k2=1, s1=1, s2=1).toarray() / scn.ko
    # rebuild P from the claimed λ_PM: a P solving (2.73) has that largest eigenvalue
    import scipy.linalg

    p = scipy.linalg.solve_continuous_lyapunov(a.T, -np.eye(a.shape[0]))
    np.testing.assert_allclose(a.T @ p + p @ a, -np.eye(a.shape[0]), atol=1e-10)
    assert lyap.lambda_PM == pytest.approx(np.linalg.eigvalsh(p).max())
    assert lyap.d == pytest.approx(1 / (2 * lyap.lambda_PM))
    # (2.85) with d = 1/(2 λ_PM) reduces to σ / (4 N² λ_PM²)
    assert lyap.mu == pytest.approx(0.5 / (4 * 16 * lyap.lambda_PM**2))
    with pytest.raises(AnalysisError, match=r"2\.77"):
        analysis.lyapunov_mu(scn.adjacency, ko=3, k1=1, k2=1, s1=1, s2=1, sigma=0.5, d=1.0 / lyap.lambda_PM)


def test_analysis_refuses_huge_dense_problems():
    with pytest.raises(AnalysisError, match="GiB"):
        analysis.check_dense_size(200, "etswarm analyze")


def test_group_eigenvalues():
    groups = analysis.group_eigenvalues(np.array([0.0, -1.0, -1.0 + 1e-9, -2.0, 0.0]), multiplicity=2)
    assert groups == [(-2.0, 2), (-1.0, 4), (0.0, 4)]


@pytest.mark.parametrize("gains", [dict(ko=3, k1=1, k2=1, s1=1, s2=1), dict(ko=2, k1=0.6, k2=1.9, s1=1, s2=1)])
def test_a_large_teams_lambda_m_is_the_same_every_time(monkeypatch, gains):
    """ARPACK (robot blocks, or the whole operator) starts from its own random vector unless given one: λ_M,
    and with it every threshold of (2.69), then differed in the last digits from one run to the next."""
    a, _ = graph.repair(graph.erdos_renyi(30, 0.15, np.random.default_rng(7)), np.arange(30.0)[:, None])
    monkeypatch.setattr(analysis, "DENSE_LIMIT", 10)
    monkeypatch.setattr(analysis, "BLOCK_DENSE_LIMIT", 5)
    np.random.seed(1)  # (ARPACK's own start draws from numpy's global state: two different draws below)
    first = analysis.lambda_max(a, **gains)
    np.random.seed(2)
    assert analysis.lambda_max(a, **gains) == first  # bit for bit
