"""The quadrature solver: exact against the analytic case, held to the diffrax solver across regimes,
both variants, sharp and smooth, differentiable like it, and the stops that a coarse scan misses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_trajectory import analytic_case_A

import sinkrise as sr
from sinkrise._simulate import _as_array_params, _solve_batch

OPTS = dict(t1=30.0, n_save=31, rtol=1e-8, atol=1e-10, eq_tol=1e-4, max_steps=16384, n_grid=256, checkpoints=None,
            n_nodes=64, n_newton=1)  # fmt: skip


def test_matches_analytic_solution_and_event_time():
    p = sr.Params.paper(vc=sr.ConstantVc(v=100.0))
    h_of_t, t_s = analytic_case_A(p, 0.1, 3.0, 0.6)
    tr = sr.simulate(0.1, 3.0, 0.6, p, t1=2 * t_s, n_save=201, solver="quadrature")
    assert tr.fate_name == "surface"
    np.testing.assert_allclose(float(tr.event_time), t_s, rtol=1e-10)
    t, h = np.asarray(tr.t), np.asarray(tr.h)
    before = t < t_s
    np.testing.assert_allclose(h[before], h_of_t(t[before]), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(h[~before], float(p.R), rtol=1e-12)


def test_error_converges_with_nodes():
    """Without the Newton step the error is the Hermite interpolant's and falls with the panels."""
    p = sr.Params.paper(vc=sr.ConstantVc(v=100.0))
    h_of_t, t_s = analytic_case_A(p, 0.1, 3.0, 0.6)
    errors = []
    for n in (8, 16, 32):
        tr = sr.simulate(0.1, 3.0, 0.6, p, t1=0.9 * t_s, n_save=51, solver="quadrature", n_nodes=n, n_newton=0)
        errors.append(np.max(np.abs(np.asarray(tr.h) - h_of_t(np.asarray(tr.t)))))
    slopes = np.diff(np.log2(errors))
    assert np.all(slopes < -2.5), errors  # cubic Hermite: about 4th order
    assert errors[-1] < 1e-7


# stops inside one cell of the equilibrium scan, which the scan used to pass over: a sliding
# equilibrium followed in the same cell by a regular root and a second jump (sharp paper variant),
# and a pair of regular roots closer than the scan spacing (smooth paper variant)
CELL_STOPS = {
    ("paper", None): (0.1576923076923077, 1.4871794871794872, 0.0990158518),
    # with the logistic switch of dcbe515 this point had a root sharing a scan cell with another;
    # with today's soft switch (`sinkrise.DEFAULT_SWITCH`) dh/dt has one sign change on the way,
    # at 0.1809553 m (a 200001-point scan), which both solvers find
    ("paper", 0.02): (0.07564102564102565, 4.897435897435898, 0.1809553329),
}


# the calibration's configuration runs by default; the others (about 1.5 min each on the 2-core
# machine, nearly all compilation) with `-m slow`
@pytest.mark.parametrize(
    "variant,smooth",
    [("derived", 0.02), pytest.param("derived", None, marks=pytest.mark.slow),
     pytest.param("paper", None, marks=pytest.mark.slow), pytest.param("paper", 0.02, marks=pytest.mark.slow)],
)  # fmt: skip
def test_agrees_with_diffrax_over_the_plane(variant, smooth):
    """A 12 x 12 grid of the (A, f) plane from h0 = 0.5 m: every regime, every fate; same fate and
    event time, depths within 1e-5 m on 95 % of the trajectories and 5e-4 m on all (the worst are
    smooth-model trajectories whose dh/dt has a feature narrower than the scan spacing, where the
    node placement cannot see it: benchmarks/log.md). Both solvers stop at the first zero of
    dh/dt also where it shares a scan cell with others (`CELL_STOPS`)."""
    p = _as_array_params(sr.Params.paper())
    A, f = np.meshgrid(np.linspace(0.05, 0.25, 12), np.linspace(1.0, 20.0, 12), indexing="ij")
    A, f = A.ravel(), f.ravel()
    cell = CELL_STOPS.get((variant, smooth))
    if cell is not None:
        A, f = np.append(A, cell[0]), np.append(f, cell[1])
    a, ff = jnp.asarray(A), jnp.asarray(f)
    h0 = jnp.full(a.shape, 0.5)
    ref = _solve_batch(a, ff, h0, p, variant=variant, smooth=smooth, solver="diffrax", **OPTS)
    q = _solve_batch(a, ff, h0, p, variant=variant, smooth=smooth, solver="quadrature", **OPTS)
    assert bool(np.all(q.solver_ok)) and bool(np.all(ref.solver_ok))
    fates = np.asarray(ref.fate)
    assert len(set(fates.tolist())) >= 3  # the grid reaches several fates
    np.testing.assert_array_equal(np.asarray(q.fate), fates)
    et_r, et_q = np.asarray(ref.event_time), np.asarray(q.event_time)
    fin = np.isfinite(et_r)
    np.testing.assert_array_equal(np.isfinite(et_q), fin)
    # an equilibrium's event time (within eq_tol of it, on an exponential approach) is the least
    # accurate figure of either solver
    np.testing.assert_allclose(et_q[fin], et_r[fin], rtol=1e-2, atol=1e-3)
    dh = np.abs(np.asarray(q.h) - np.asarray(ref.h)).max(axis=1)
    assert dh.max() < 5e-4, dh.max()
    assert np.quantile(dh, 0.95) < 1e-5, np.quantile(dh, 0.95)
    np.testing.assert_allclose(np.asarray(q.equilibrium_depth), np.asarray(ref.equilibrium_depth), atol=1e-9)
    if cell is not None:
        for tr in (ref, q):
            assert sr.FATES[int(tr.fate[-1])] == "equilibrium"
            np.testing.assert_allclose(float(tr.equilibrium_depth[-1]), cell[2], atol=1e-9)


CASES = jnp.array([[0.1, 12.0], [0.15, 3.0], [0.1, 6.0]])  # bottom, surface, equilibrium


def _losses(C, C_sink, p, solver):
    q = sr.Params(R=p.R, rho_m=p.rho_m, rho_b=p.rho_b, H=p.H, g=p.g, C=C, C_sink=C_sink, alpha=p.alpha,
                  beta=p.beta, eta=p.eta, vc=p.vc)  # fmt: skip

    def one(A, f):
        tr = sr.trajectory(A, f, 0.5, q, "derived", 0.02, t1=6.0, n_save=13, solver=solver, n_nodes=64)
        return jnp.sum(tr.h**2) + jnp.where(jnp.isfinite(tr.event_time), tr.event_time, 0.0)

    return jax.vmap(one)(CASES[:, 0], CASES[:, 1])


@pytest.mark.extended
def test_gradient_matches_finite_differences_and_diffrax():
    """d/dC and d/dC_sink of depths plus event time, for a bottom, a surface and an equilibrium
    trajectory: against central differences (which also move the quadrature nodes, hence 1 %)
    and against the diffrax solver's gradient (3 %: the equilibrium's event time, on its
    exponential approach, is the least accurate figure of either solver)."""
    p = _as_array_params(sr.Params.paper())
    fn = jax.jit(lambda c, cs: _losses(c, cs, p, "quadrature"))
    jac = jax.jit(jax.jacrev(lambda c, cs: _losses(c, cs, p, "quadrature"), argnums=(0, 1)))
    g = np.stack([np.asarray(x) for x in jac(p.C, p.C_sink)], axis=1)
    eps_c, eps_s = 1e-3 * float(p.C), 1e-3 * float(p.C_sink)
    fd_c = (fn(p.C + eps_c, p.C_sink) - fn(p.C - eps_c, p.C_sink)) / (2 * eps_c)
    fd_s = (fn(p.C, p.C_sink + eps_s) - fn(p.C, p.C_sink - eps_s)) / (2 * eps_s)
    np.testing.assert_allclose(g, np.stack([fd_c, fd_s], axis=1), rtol=1e-2)
    jac_d = jax.jit(jax.jacrev(lambda c, cs: _losses(c, cs, p, "diffrax"), argnums=(0, 1)))
    ref = np.stack([np.asarray(x) for x in jac_d(p.C, p.C_sink)], axis=1)
    np.testing.assert_allclose(g, ref, rtol=3e-2)


# sharp: a trajectory that crosses regime jumps on its way (moving at t1), two that stop at an
# equilibrium, one that reaches the bottom; smooth: the same points with the soft switch
ADJOINT_CASES = [(0.097, 4.93, None), (0.068, 5.59, None), (0.049, 6.24, None), (0.1, 12.0, None),
                 (0.097, 4.93, 0.02), (0.05, 6.0, 0.02), (0.15, 3.0, 0.02)]  # fmt: skip


@pytest.mark.parametrize("A,f,smooth", ADJOINT_CASES)
def test_adjoint_gradient_matches_finite_differences(A, f, smooth):
    """The exact-sensitivity gradient (`adjoint=True`, the default) of the depths at the save
    times against central differences of the same solver's values at x's own nodes, fixed
    (`quadrature_nodes`; 1e-3, the sharp model's jump nodes still move), and with the soft switch
    against reverse mode through the discretisation (`adjoint=False`, 1e-4). Soft switch: C, v_inf, the amplitude, the frequency and h0. Sharp: C
    and h0 only, the inputs that do not move the A/B switch, since neither solver differentiates
    the location of a jump that a trajectory crosses (`sinkrise._quadrature`); on these crossing
    trajectories the adjoint's dL/dC is within 1e-3 of the differences where diffrax's reverse mode
    (its steps straddle the jump) was measured 1.3-5x off."""
    import equinox as eqx

    from sinkrise._quadrature import quadrature_nodes, trajectory_quadrature

    p = _as_array_params(sr.Params.paper())
    w = jnp.linspace(1.0, 2.0, 21)

    def loss(x, adjoint=True, u_nodes=None):
        C, v_inf, a, ff, h0 = x
        q = eqx.tree_at(lambda t: (t.C, t.vc.v_inf), p, (C, v_inf))
        tr = trajectory_quadrature(a, ff, h0, q, "derived", smooth, t1=20.0, n_save=21, n_nodes=64, n_newton=1,
                                   adjoint=adjoint, u_nodes=u_nodes)  # fmt: skip
        return jnp.sum(w * tr.h**2)

    x = jnp.array([float(p.C), float(p.vc.v_inf), A, f, 0.5])
    g = jax.jit(jax.grad(loss))(x)
    assert bool(jnp.all(jnp.isfinite(g)))
    # the differences at x's own nodes, fixed: the adaptive layout moves with the parameters and its
    # discretisation error (~1e-6 m on the sharp crossing trajectories) would show in them
    nodes = quadrature_nodes(A, f, 0.5, p, "derived", smooth, n_nodes=64)
    f_ = jax.jit(lambda y: loss(y, u_nodes=nodes))
    # the sharp model's node pairs at its jumps move with the parameters: a wider step averages that out
    idx, eps = ([0, 4], 1e-3 * x) if smooth is None else (list(range(5)), 1e-5 * x)
    fd = jnp.array([(f_(x.at[i].add(eps[i])) - f_(x.at[i].add(-eps[i]))) / (2 * eps[i]) for i in range(5)])
    scale = jnp.abs(fd * x)[jnp.array(idx)]  # relative sensitivities x dL/dx, so units do not matter
    np.testing.assert_allclose(np.asarray(g * x)[idx], np.asarray(fd * x)[idx], rtol=1e-3,
                               atol=1e-3 * float(scale.max()))  # fmt: skip
    if smooth is not None:
        g_disc = jax.jit(jax.grad(lambda y: loss(y, adjoint=False)))(x)
        np.testing.assert_allclose(np.asarray(g * x), np.asarray(g_disc * x), rtol=1e-4,
                                   atol=1e-4 * float(scale.max()))  # fmt: skip


def test_adjoint_event_time_and_values():
    """The exact-sensitivity path leaves every value unchanged (to rounding: value + (linear part -
    its value)), and the event time's gradient (a
    bottom, a surface and an equilibrium, soft switch) matches central differences."""
    import equinox as eqx

    from sinkrise._quadrature import trajectory_quadrature

    p = _as_array_params(sr.Params.paper())
    kw = dict(t1=80.0, n_save=31, n_nodes=64, n_newton=1)
    for A, f in [(0.1, 12.0), (0.1, 2.0), (0.1, 6.0)]:  # bottom, surface, equilibrium
        a, b = (trajectory_quadrature(A, f, 0.5, p, "derived", 0.02, adjoint=adj, **kw) for adj in (True, False))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-15)  # rounding only

        def t_end(C, A=A, f=f):
            q = eqx.tree_at(lambda t: t.C, p, C)
            return trajectory_quadrature(A, f, 0.5, q, "derived", 0.02, **kw).event_time

        C = p.C
        assert np.isfinite(float(t_end(C)))
        g = float(jax.grad(t_end)(C))
        eps = 1e-5 * float(C)
        fd = (float(t_end(C + eps)) - float(t_end(C - eps))) / (2 * eps)
        np.testing.assert_allclose(g, fd, rtol=1e-3)


@pytest.mark.slow
def test_no_nan_gradient_over_the_plane():
    """Every parameter's gradient is finite for trajectories of every fate, sharp model (the
    smooth one is covered by the calibration tests, whose likelihood can use this solver)."""
    p = _as_array_params(sr.Params.paper())
    A, f = np.meshgrid(np.linspace(0.05, 0.25, 6), np.linspace(1.0, 20.0, 6), indexing="ij")
    a, ff = jnp.asarray(A.ravel()), jnp.asarray(f.ravel())

    def loss(params):
        tr = _solve_batch(a, ff, jnp.full(a.shape, 0.5), params, variant="derived", smooth=None,
                          solver="quadrature", **OPTS)  # fmt: skip
        return jnp.mean(tr.h**2) + jnp.mean(jnp.where(jnp.isfinite(tr.event_time), tr.event_time, 0.0))

    g = jax.grad(loss)(p)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(g))


def test_unknown_solver_is_a_clear_error():
    with pytest.raises(sr.ParameterError, match="`solver` must be one of diffrax, quadrature"):
        sr.simulate(0.1, 4.0, 0.5, solver="rk4")


def test_fixed_nodes_reproduce_the_layout_and_stay_fixed():
    """`quadrature_nodes` is the layout `trajectory_quadrature` makes from its scan: passed back as
    `u_nodes` at the same point it gives the same trajectory; at another point the given nodes are
    kept (the result differs from the adaptive one, but only by the discretisation)."""
    from sinkrise._quadrature import quadrature_nodes, trajectory_quadrature

    p = sr.Params.paper()
    kw = dict(smooth=0.02, t1=20.0, n_save=41, n_grid=64, n_nodes=48, n_newton=0)
    u = quadrature_nodes(0.1, 4.0, 0.5, p, "derived", 0.02, n_grid=64, n_nodes=48, t1=20.0)
    assert u.shape == (49,) and float(u[0]) == 0.0 and float(u[-1]) == 1.0 and bool(jnp.all(jnp.diff(u) >= 0))
    adaptive = trajectory_quadrature(0.1, 4.0, 0.5, p, "derived", **kw)
    fixed = trajectory_quadrature(0.1, 4.0, 0.5, p, "derived", u_nodes=u, **kw)
    np.testing.assert_array_equal(np.asarray(fixed.h), np.asarray(adaptive.h))
    q = sr.Params.paper(C=1.3 * p.C)
    other = trajectory_quadrature(0.1, 4.0, 0.5, q, "derived", u_nodes=u, **kw)
    own = trajectory_quadrature(0.1, 4.0, 0.5, q, "derived", **kw)
    assert not np.array_equal(np.asarray(other.h), np.asarray(own.h))
    np.testing.assert_allclose(np.asarray(other.h), np.asarray(own.h), atol=1e-4)


# (A, f) of the 10^4 bench grid's worst trajectories before the graded nodes (sharp model, h0 0.5):
# a jump crossed into a rate near zero (-3.3e-5 m/s, then F0 + c sqrt(x)), its error 2.6e-5 m; a
# kink of dh/dt at a dip (the BII/BIII switch) before a sliding equilibrium, 1.7e-5 m
GRADED_CASES = [(0.08636363636363636, 5.222222222222222), (0.10858585858585859, 5.6060606060606055)]


@pytest.mark.parametrize("A,f", GRADED_CASES)
def test_graded_nodes_resolve_near_singular_rates(A, f):
    """Nodes graded towards a jump whose far side starts near zero, and one at a dip's kink
    (`_graded_nodes`), bring these trajectories to within 4e-6 m of diffrax at rtol 1e-12 with the
    bench's 64 panels (diffrax at the bench's rtol 1e-8 is 1.1e-5 m off on the first)."""
    p = sr.Params.paper()
    kw = dict(smooth=None, t1=30.0, n_save=31)
    ref = sr.trajectory(A, f, 0.5, p, rtol=1e-12, atol=1e-14, max_steps=100000, **kw)
    q = sr.trajectory(A, f, 0.5, p, solver="quadrature", n_nodes=64, n_newton=1, **kw)
    assert sr.FATES[int(q.fate)] == sr.FATES[int(ref.fate)]
    assert float(np.max(np.abs(np.asarray(q.h) - np.asarray(ref.h)))) < 4e-6


def test_panel_newton_inverts_the_panels_polynomial():
    """`_panel_newton` on a panel whose dt/du is a quintic in s (exactly the panel polynomial's
    degree at 4 Gauss points): from a crude start, its steps reach the u with t(u) = tau to 1e-12,
    with no correction term (the Gauss-Legendre time of a quintic is exact), and its du/dt is
    1 / (dt/du) there."""
    from sinkrise._quadrature import _panel_newton, _panel_polynomials

    order = 4
    x, _ = np.polynomial.legendre.leggauss(order)
    s_pts = np.concatenate([[-1.0], x, [1.0]])
    coef = np.array([2.0, 0.5, -0.3, 0.2, 0.1, -0.05])  # dt/du in s, positive on [-1, 1]
    poly = np.polynomial.Polynomial(coef)
    u_left, half = 0.3, 0.05
    dt_panel = half * (poly.integ()(1.0) - poly.integ()(-1.0))
    g = jnp.asarray(poly(s_pts))[None, :]
    time_coef, misfit = _panel_polynomials(g, jnp.array([half]), jnp.array([dt_panel]), jnp.ones(1), order)
    # t(s) from the left node, in powers of s: half times the antiderivative, no correction
    exact = half * (poly.integ() - poly.integ()(-1.0)).coef
    np.testing.assert_allclose(np.asarray(time_coef[0]), exact, atol=1e-14)
    assert float(misfit[0]) < 1e-3 * dt_panel
    s_true = np.array([-0.9, -0.2, 0.4, 0.95])
    tau = half * (poly.integ()(s_true) - poly.integ()(-1.0))
    n = len(s_true)
    u, du_dt = _panel_newton(jnp.full(n, u_left + half), jnp.asarray(tau), jnp.full(n, u_left), jnp.full(n, half),
                             jnp.repeat(time_coef, n, axis=0), 8, 0.0)  # fmt: skip
    np.testing.assert_allclose(np.asarray(u), u_left + half * (1.0 + s_true), atol=1e-12)
    np.testing.assert_allclose(np.asarray(du_dt), 1.0 / poly(s_true), rtol=1e-10)


def test_save_times_in_a_poorly_fitted_panel_take_fresh_newton_steps():
    """Save times are refined on their panel's polynomial of dt/du, with new rates only at the
    few in the worst-fitted panels (`_quadrature._FRESH`). This trajectory (sharp, from the 40 x 40
    bench sample) slows sharply just before t = 18 s; there the polynomial alone is 1.0e-5 m off
    diffrax at rtol 1e-12, and the fresh step brings it to 2.6e-6 m, as a fresh step at every save
    time did (after 18 s the error is the panels' quadrature, 6e-6 m)."""
    A, f = 0.055128205128205134, 5.871794871794871
    p = sr.Params.paper()
    kw = dict(smooth=None, t1=30.0, n_save=31)
    ref = sr.trajectory(A, f, 0.5, p, rtol=1e-12, atol=1e-14, max_steps=100000, **kw)
    q = sr.trajectory(A, f, 0.5, p, solver="quadrature", n_nodes=64, n_newton=1, **kw)
    err = np.abs(np.asarray(q.h) - np.asarray(ref.h))
    t = np.asarray(q.t)
    assert err[t <= 18.0].max() < 4e-6 and err.max() < 7e-6


def test_window_puts_the_panels_where_the_save_times_are():
    """A trajectory still moving at its last save time (a lab DEM run, A = 0.1 m, f = 10 Hz, at a
    `derived` posterior draw, the likelihood's settings): laid out over the whole path to the
    surface, 28 of its 32 panels lay past the save times and the depths were 8.9e-5 m off a tight
    diffrax solve; laid out over the window (`_window_cut`) they are within 1e-5 m. A trajectory
    that stops inside its save times (the same one, saved to 200 s) gets the same layout either
    way, bit for bit."""
    from sinkrise._quadrature import quadrature_nodes

    p = sr.Params.paper(C=1960.96, C_sink=1.01249e-5, alpha=0.534588, beta=0.0068774, H=0.6047,
                        vc=sr.SaturatingVc(v_inf=7.73613, length=0.0945248))  # fmt: skip
    A, f, h0, t = 0.1, 10.0, 0.3047, jnp.linspace(0.0, 7.9745, 161)
    like = dict(n_grid=48, n_nodes=32, n_newton=0, adjoint=False)
    ref = sr.trajectory(A, f, h0, p, "derived", 0.02, save_times=t, rtol=1e-12, atol=1e-14, max_steps=16384)
    assert ref.fate_name == "moving"
    err, past = {}, {}
    for window in (False, True):
        q = sr.trajectory(A, f, h0, p, "derived", 0.02, save_times=t, solver="quadrature", window=window, **like)
        assert q.fate_name == "moving" and not np.isfinite(float(q.event_time))
        err[window] = float(np.max(np.abs(np.asarray(q.h - ref.h))))
        u = np.asarray(quadrature_nodes(A, f, h0, p, "derived", 0.02, n_grid=48, n_nodes=32, save_times=t,
                                        window=window))  # fmt: skip
        reach = (float(ref.h[-1]) - h0) / (float(p.R) - h0)  # u at the last save time (u is linear in h here)
        past[window] = int(np.sum(u[1:] > reach))  # panels that end past the last save time
    assert past[False] >= 28 and past[True] <= past[False] // 2, past
    assert err[False] > 5e-5 and err[True] < 1e-5, err
    # the surface reached at 116 s, inside the save times: the same nodes
    ts = jnp.linspace(0.0, 200.0, 41)
    same = [np.asarray(quadrature_nodes(A, f, h0, p, "derived", 0.02, n_grid=48, n_nodes=32, save_times=ts,
                                        window=w)) for w in (False, True)]  # fmt: skip
    np.testing.assert_array_equal(same[0], same[1])
