"""WarmQP: the direct path to OSQP's compiled solver gives what OSQP's public class gives.

Same problem, same sequence of (q, l, u) updates, warm-started both ways: every solve must
return the same status, iteration count and solution. Bit-identical is the expectation (the
same compiled solver is called with the same arrays); 1e-12 leaves room only for the
wrapper's float conversions.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from flexlink_control.warm_qp import WarmQP


def _problem(rng, n=12, m=20):
    M = rng.normal(size=(n, n))
    P = sp.triu(sp.csc_matrix(M @ M.T + n * np.eye(n)), format="csc")
    A = sp.csc_matrix(rng.normal(size=(m, n)))
    l = np.full(m, -np.inf)
    u = rng.uniform(0.5, 2.0, size=m)
    l[: m // 2] = -u[: m // 2]
    return P, rng.normal(size=n), A, l, u


def test_compiled_path_matches_the_public_api_over_a_warm_started_sequence():
    rng = np.random.default_rng(3)
    P, q, A, l, u = _problem(rng)
    fast = WarmQP(P, q, A, l.copy(), u.copy(), verbose=False, polishing=True)
    l = fast.clip_bounds(l.copy())
    public = WarmQP(P, q, A, l.copy(), u.copy(), public_api_only=True, verbose=False,
                    polishing=True)
    assert fast.uses_compiled_solver and not public.uses_compiled_solver
    for _ in range(30):
        q = q + 0.1 * rng.normal(size=q.size)
        u_new = u * rng.uniform(0.8, 1.2, size=u.size)
        l_new = np.where(l > -1e30, -u_new, -1e30)
        a = fast.solve(q.copy(), l_new.copy(), u_new.copy())
        b = public.solve(q.copy(), l_new.copy(), u_new.copy())
        assert a.status_val == b.status_val == 1
        assert a.iterations == b.iterations
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-12)


def test_infinite_bounds_are_clipped_to_osqp_infinity_in_place():
    rng = np.random.default_rng(4)
    P, q, A, l, u = _problem(rng)
    WarmQP(P, q, A, l, u, verbose=False)
    assert np.all(np.isfinite(l)) and l.min() == -1e30   # the caller's array, clipped at set-up
    with pytest.raises(TypeError, match="float64"):
        WarmQP(P, q, A, l.tolist(), u, verbose=False)


@pytest.mark.parametrize("bad", ["q", "l", "P"])
def test_shapes_are_checked(bad):
    rng = np.random.default_rng(5)
    P, q, A, l, u = _problem(rng)
    args = {"P": P, "q": q, "A": A, "l": l, "u": u}
    args[bad] = {"q": q[:-1], "l": l[:-1], "P": sp.csc_matrix(np.eye(3))}[bad]
    with pytest.raises(ValueError, match=f"WarmQP: {bad}|WarmQP: P must"):
        WarmQP(**args)
