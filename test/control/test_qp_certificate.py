"""The KKT certificate on QPs whose solution is known in closed form.

min 1/2 (x1^2 + x2^2) - 2 x1 - x2/2  s.t.  x1 <= 1,  -1 <= x2 <= 1:
the unconstrained optimum (2, 0.5) breaks x1 <= 1, so x = (1, 0.5) with the upper bound of row 0
active and its dual y0 = 2 - 1 = 1 (stationarity x1 - 2 + y0 = 0), row 1 inactive (y1 = 0).
"""
import math

import numpy as np
import pytest

from flexlink_control.qp_certificate import is_certified, kkt_residuals

P = np.eye(2)
q = np.array([-2.0, -0.5])
A = np.eye(2)
l = np.array([-1e30, -1.0])
u = np.array([1.0, 1.0])
X = np.array([1.0, 0.5])
Y = np.array([1.0, 0.0])


def test_the_exact_solution_is_certified_with_zero_residuals():
    assert kkt_residuals(P, q, A, l, u, X, Y) == (0.0, 0.0, 0.0)
    assert is_certified(P, q, A, l, u, X, Y, 1e-12) == (True, 0.0)


@pytest.mark.parametrize("x, y, which", [
    ([1.001, 0.5], [1.0, 0.0], 0),     # infeasible by 1e-3: primal residual 1e-3 / (1 + 1)
    ([1.0, 0.5], [1.1, 0.0], 1),       # wrong dual: stationarity off by 0.1
    ([0.9, 0.5], [1.1, 0.0], 2),       # stationary but the "active" bound is 0.1 away
    ([1.0, 0.5], [1.0, -0.2], 1),      # negative dual on an inactive lower bound
])
def test_a_perturbed_solution_fails_the_residual_it_breaks(x, y, which):
    res = kkt_residuals(P, q, A, l, u, np.array(x), np.array(y))
    assert res[which] > 1e-4, res
    assert not is_certified(P, q, A, l, u, np.array(x), np.array(y), 1e-6)[0]


def test_a_dual_on_a_side_without_a_bound_is_not_certified():
    # y0 < 0 claims the lower bound of row 0, which is -inf (no bound).
    x = np.array([1.0, 0.5])
    y = np.array([-1e-3, 0.0])
    assert kkt_residuals(P, q, A, l, u, x, y)[2] > 0


@pytest.mark.parametrize("bad", ["x", "y"])
def test_non_finite_is_never_certified(bad):
    x, y = X.copy(), Y.copy()
    (x if bad == "x" else y)[0] = math.nan
    ok, worst = is_certified(P, q, A, l, u, x, y, 1e-6)
    assert not ok and worst == math.inf


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="y must have shape"):
        kkt_residuals(P, q, A, l, u, X, Y[:1])
