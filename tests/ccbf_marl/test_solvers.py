"""Closed-form projections against OSQP and an exact active-set solver (daqp) on one problem set."""

from __future__ import annotations

import daqp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from ccbf_marl.solvers import (
    OSQPBoxHalfspace,
    line_disc_interval,
    project_box_halfspace,
    project_disc_halfspace,
    project_two_discs,
    quiet_c_stdout,
)

N_PROBLEMS = 10_000


def box_halfspace_problems(seed: int = 0, n: int = N_PROBLEMS, c: int = 2):
    """Random box + one half-space problems, with infeasible and degenerate (a ≈ 0) ones mixed in."""
    rng = np.random.default_rng(seed)
    lo = np.array([0.0, -1.0])[:c] if c == 2 else -rng.uniform(0.1, 1, c)
    hi = np.array([0.1, 1.0])[:c] if c == 2 else rng.uniform(0.1, 1, c)
    z = rng.uniform(-0.5, 0.5, (n, c)) * (hi - lo) * 3 + 0.5 * (lo + hi)
    a = rng.normal(size=(n, c))
    kind = rng.integers(0, 5, n)
    a[kind == 0] *= 1e-14                                   # degenerate
    a[kind == 1, 1:] = 0.0                                  # the unicycle's case: only v matters
    umax = np.einsum("ic,ic->i", a, np.where(a > 0, hi, lo))
    umin = np.einsum("ic,ic->i", a, np.where(a > 0, lo, hi))
    b = umin + rng.uniform(-0.2, 1.3, n) * (umax - umin)    # ~23 % infeasible
    b[kind == 0] = rng.normal(size=(kind == 0).sum()) * 1e-3
    return z, lo, hi, a, b


def daqp_reference(z, lo, hi, a, b):
    x_all, ok_all = np.zeros_like(z), np.zeros(len(z), dtype=bool)
    c = z.shape[1]
    H = np.eye(c)
    for i in range(len(z)):
        x, _, flag, _ = daqp.solve(H, -z[i], a[i][None, :], np.r_[hi, 1e30], np.r_[lo, b[i]],
                                   np.zeros(c + 1, dtype=np.int32))
        ok_all[i] = flag == 1
        x_all[i] = x
    return x_all, ok_all


def osqp_reference(z, lo, hi, a, b):
    c = z.shape[1]
    P = sp.identity(c, format="csc")
    A = sp.csc_matrix(np.vstack([np.ones((1, c)), np.eye(c)]))
    prob = osqp.OSQP()
    prob.setup(P, np.zeros(c), A, np.r_[-np.inf, lo], np.r_[np.inf, hi], eps_abs=1e-12, eps_rel=1e-12,
               polishing=True, max_iter=100000, verbose=False)
    x_all, ok_all = np.zeros_like(z), np.zeros(len(z), dtype=bool)
    for i in range(len(z)):
        Ax = np.concatenate([[a[i, k], 1.0] for k in range(c)])
        prob.update(q=-z[i], l=np.r_[b[i], lo], Ax=Ax)
        with quiet_c_stdout():
            res = prob.solve(raise_error=False)
        ok_all[i] = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        x_all[i] = res.x
    return x_all, ok_all


@pytest.fixture(scope="module")
def problems():
    return box_halfspace_problems()


def test_closed_form_matches_active_set_reference(problems):
    z, lo, hi, a, b = problems
    u, ok = project_box_halfspace(z, lo, hi, a, b)
    ref, ref_ok = daqp_reference(z, lo, hi, a, b)
    assert 0.1 < (~ok).mean() < 0.4                         # the set really has infeasible problems
    np.testing.assert_array_equal(ok, ref_ok)
    np.testing.assert_allclose(u[ok], ref[ok], atol=1e-9, rtol=0)
    # and the answers are feasible
    assert np.all(u >= lo) and np.all(u <= hi)
    assert np.all(np.einsum("ic,ic->i", a[ok], u[ok]) >= b[ok] - 1e-12)


def test_closed_form_matches_osqp_tight(problems):
    z, lo, hi, a, b = problems
    z, a, b = z[:3000], a[:3000], b[:3000]
    u, ok = project_box_halfspace(z, lo, hi, a, b)
    ref, ref_ok = osqp_reference(z, lo, hi, a, b)
    # OSQP never calls an infeasible problem solved; at tight tolerances it fails to converge on a
    # few feasible ones (that is why its answers are checked, not trusted).
    nondeg = np.linalg.norm(a, axis=1) > 1e-9
    assert not np.any(ref_ok & ~ok)
    assert np.mean(ok[nondeg] & ~ref_ok[nondeg]) < 0.01
    both = ok & ref_ok
    np.testing.assert_allclose(u[both], ref[both], atol=1e-9, rtol=0)


def test_project_then_clip_is_wrong_often(problems):
    """The reason for the breakpoint method: projecting onto the line and then clipping is wrong."""
    z, lo, hi, a, b = problems
    u, ok = project_box_halfspace(z, lo, hi, a, b)
    active = ok & (np.einsum("ic,ic->i", a, np.clip(z, lo, hi)) < b) & (np.linalg.norm(a, axis=1) > 1e-6)
    naive = z + (np.maximum(b - np.einsum("ic,ic->i", a, z), 0) / np.einsum("ic,ic->i", a, a))[:, None] * a
    naive = np.clip(naive, lo, hi)
    wrong = np.linalg.norm(naive[active] - u[active], axis=1) > 1e-9
    assert wrong.mean() > 0.1


def test_higher_dimension_box_halfspace():
    z, lo, hi, a, b = box_halfspace_problems(seed=3, n=2000, c=4)
    u, ok = project_box_halfspace(z, lo, hi, a, b)
    ref, ref_ok = daqp_reference(z, lo, hi, a, b)
    np.testing.assert_array_equal(ok, ref_ok)
    np.testing.assert_allclose(u[ok], ref[ok], atol=1e-9, rtol=0)


def test_batched_osqp_adapter_agrees_and_checks_answers(problems):
    z, lo, hi, a, b = (arr[:200] if np.ndim(arr) and len(arr) == N_PROBLEMS else arr for arr in problems)
    feasible = np.einsum("ic,ic->i", a, np.where(a > 0, hi, lo)) >= b
    solver = OSQPBoxHalfspace(len(z), 2, lo, hi)
    u, verified, status = solver.solve(z, a, np.where(feasible, b, -np.inf))
    ref, _ = project_box_halfspace(z, lo, hi, a, b)
    assert status == "solved"
    assert np.all(verified)
    np.testing.assert_allclose(u[feasible], ref[feasible], atol=1e-7)
    # an infeasible row poisons the joint problem: the adapter must not report it as solved
    _, verified_bad, status_bad = solver.solve(z, a, b)
    assert status_bad != "solved" and not verified_bad.any()


def test_line_disc_interval_against_sampling():
    rng = np.random.default_rng(1)
    n = 2000
    rel = rng.normal(size=(n, 2)) * 0.5
    d = rng.normal(size=(n, 2)) * 0.05
    d2 = rng.uniform(-0.05, 0.6, n)
    d2[:50] = np.inf
    vlo, vhi, ok = line_disc_interval(rel, d, d2)
    v = np.linspace(-30, 30, 6001)
    inside = np.sum((rel[:, None, :] + v[None, :, None] * d[:, None, :]) ** 2, axis=2) <= d2[:, None]
    any_inside = inside.any(axis=1)
    # the sampled verdict can only miss tiny intervals between grid points
    assert np.all(ok[any_inside])
    for i in np.flatnonzero(any_inside & np.isfinite(d2))[:500]:
        vs = v[inside[i]]
        assert vlo[i] <= vs.min() + 1e-9 and vhi[i] >= vs.max() - 0.011
    sel = ok & np.isfinite(d2)
    with np.errstate(invalid="ignore"):
        mid = np.where(sel, 0.5 * (vlo + vhi), 0.0)
    assert np.all(np.sum((rel[sel] + mid[sel, None] * d[sel]) ** 2, axis=1) <= d2[sel] + 1e-12)


def _boundary_candidates(c0, r0, c1, r1, k=20000):
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t)], axis=1)
    pts = [c0 + r0 * ring] + ([c1 + r1 * ring] if np.isfinite(r1) else [])
    pts = np.vstack(pts)
    keep = (np.linalg.norm(pts - c0, axis=1) <= r0 + 1e-12) & (
        np.linalg.norm(pts - c1, axis=1) <= r1 + 1e-12 if np.isfinite(r1) else True)
    return pts[keep]


def test_two_discs_projection_is_nearest_feasible_point():
    rng = np.random.default_rng(2)
    n = 300
    z = rng.normal(size=(n, 2))
    c0 = np.zeros(2)
    r0 = 0.5 * np.ones(n)
    c1 = rng.normal(size=(n, 2)) * 0.6
    r1 = rng.uniform(0.05, 1.0, n)
    r1[:20] = np.inf
    u, ok = project_two_discs(z, c0, r0, c1, r1)
    for i in range(n):
        cand = _boundary_candidates(c0, r0[i], c1[i], r1[i])
        z_feasible = np.linalg.norm(z[i]) <= r0[i] and (np.linalg.norm(z[i] - c1[i]) <= r1[i])
        if not cand.size and not z_feasible:
            assert not ok[i]
            continue
        assert ok[i]
        assert np.linalg.norm(u[i] - c0) <= r0[i] + 1e-12
        assert np.linalg.norm(u[i] - c1[i]) <= r1[i] + 1e-12
        best = 0.0 if z_feasible else np.min(np.linalg.norm(cand - z[i], axis=1))
        assert np.linalg.norm(u[i] - z[i]) <= best + 1e-6


def test_disc_halfspace_projection_is_nearest_feasible_point():
    rng = np.random.default_rng(4)
    n = 300
    z = rng.normal(size=(n, 2)) * 0.2
    a = rng.normal(size=(n, 2))
    b = rng.normal(size=n) * 0.1
    r = 0.1
    u, ok = project_disc_halfspace(z, np.zeros(2), r, a, b)
    t = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    ring = r * np.stack([np.cos(t), np.sin(t)], axis=1)
    for i in range(n):
        on_ring = ring[ring @ a[i] >= b[i]]
        na = np.linalg.norm(a[i])
        foot = a[i] * b[i] / na**2
        perp = np.array([-a[i, 1], a[i, 0]]) / na
        h = np.sqrt(max(r**2 - foot @ foot, 0.0))
        s = np.linspace(-h, h, 2001)
        on_line = foot + s[:, None] * perp
        on_line = on_line[np.linalg.norm(on_line, axis=1) <= r]
        cand = np.vstack([on_ring, on_line])
        z_ok = np.linalg.norm(z[i]) <= r and a[i] @ z[i] >= b[i]
        if not cand.size and not z_ok:
            assert not ok[i]
            continue
        assert ok[i]
        assert np.linalg.norm(u[i]) <= r + 1e-12 and a[i] @ u[i] >= b[i] - 1e-12
        best = 0.0 if z_ok else np.min(np.linalg.norm(cand - z[i], axis=1))
        assert np.linalg.norm(u[i] - z[i]) <= best + 1e-6
