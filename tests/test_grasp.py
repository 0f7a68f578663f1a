"""Tests of the grasp algebra (docs/method.md section 4, (3.31)-(3.34), (3.60)) and of
the transpose pseudo-inverses of section 5, against the explicit block matrices
and inverses of tests/independent_algebra.py, identities and physics."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from independent_algebra import grasp_matrices, jt_pinv

from dualarm_drake.math.grasp import (
    GraspGeometry,
    V_dual_times,
    V_times,
    W_pinv_times,
    W_times,
    centre_of_mass_in_world,
    dynamically_consistent_transpose_pinv_times,
    external_wrench,
    grasp_matrix,
    grasp_matrix_pinv,
    internal_force_basis,
    internal_force_basis_dual,
    internal_force_basis_dual_closed_form,
    internal_wrench,
    transpose_pinv_times,
)

G = 9.81
RTOL = 1e-10

_coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
_point = arrays(np.float64, 3, elements=_coord)
_value = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def grasp_geometries(draw):
    """(p1, p2, p_o) in a +-1 m box, |p1 - p2| >= 1 cm, p_o off the midpoint."""
    p1 = draw(_point)
    p2 = draw(_point.filter(lambda p: np.linalg.norm(p - p1) >= 1e-2))
    po = draw(_point.filter(lambda p: np.linalg.norm(p - (p1 + p2) / 2) >= 1e-2))
    return p1, p2, po


def _close(actual, expected, scale=1.0):
    """Scale-aware comparison: |a - e| <= RTOL * (1 + scale + |e|)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    atol = RTOL * (1.0 + scale + np.max(np.abs(expected), initial=0.0))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=atol)


def _split(h):
    return h[0:3], h[3:6], h[6:9], h[9:12]


@pytest.fixture(scope="module", autouse=True)
def _load_compiled():
    """Loads (or compiles) the compiled maps once, outside hypothesis's per-example deadline."""
    GraspGeometry.from_points(*_GOOD)
    internal_force_basis_dual_closed_form(*_GOOD[:2])


# ------------------------------------------- the code against explicit matrices

@settings(max_examples=200)
@given(grasp_geometries())
def test_matrices_equal_the_block_formulas(geom):
    """W, W# (3.34), V and V# (3.60) against the block matrices of docs/method.md section 4
    (independent_algebra: explicit S(r) blocks, V# = last rows of inv([W# V]))."""
    p1, p2, po = geom
    W, Wp, V, Vd = grasp_matrices(p1, p2, po)
    _close(grasp_matrix(p1, p2, po), W)
    _close(grasp_matrix_pinv(p1, p2, po), Wp)
    _close(internal_force_basis(p1, p2), V)
    _close(internal_force_basis_dual(p1, p2, po), Vd)
    _close(internal_force_basis_dual_closed_form(p1, p2), Vd)


@settings(max_examples=200)
@given(grasp_geometries(), arrays(np.float64, 12, elements=_value), arrays(np.float64, 6, elements=_value))
def test_products_equal_matrix_times_vector(geom, h, x):
    """The compiled products of the hot path, and their numpy source (.py_func),
    against the independent block matrices."""
    p1, p2, po = geom
    W, Wp, V, Vd = grasp_matrices(p1, p2, po)
    for impl in (lambda f: f, lambda f: f.py_func):
        _close(impl(W_times)(p1, p2, po, h), W @ h, 10)
        _close(impl(W_pinv_times)(p1, p2, po, x), Wp @ x, 10)
        _close(impl(V_times)(p1, p2, x), V @ x, 10)
        _close(impl(V_dual_times)(p1, p2, h), Vd @ h, 10)


def _pose34(R, p):
    """[R | p] (3x4) laid out like RigidTransform.GetAsMatrix34() (column-major)."""
    return np.asfortranarray(np.column_stack([R, p]))


@pytest.mark.parametrize("seed", range(3))
def test_centre_of_mass_in_world(seed):
    rng = np.random.default_rng(seed)
    R, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    p1, p_G1Ocm_G1 = rng.standard_normal(3), rng.standard_normal(3)
    expected = p1 + R @ p_G1Ocm_G1
    np.testing.assert_allclose(centre_of_mass_in_world(_pose34(R, p1), p_G1Ocm_G1), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(centre_of_mass_in_world(np.column_stack([R, p1]), p_G1Ocm_G1), expected,
                               rtol=0, atol=1e-14)  # C order too


def _random_spd(rng, n):
    A = rng.standard_normal((n, n))
    return A @ A.T + n * np.eye(n)


@pytest.mark.parametrize("seed", range(5))
def test_transpose_pinvs_match_explicit_inverses(seed):
    """(J J^T)^-1 J t and (J M^-1 J^T)^-1 J M^-1 t (docs/method.md section 5) against explicit
    inverses, and the defining identity J^T (J^T)# = projector onto the range of J^T:
    (J^T)# J^T = I."""
    rng = np.random.default_rng(seed)
    J, M, t = rng.standard_normal((6, 7)), _random_spd(rng, 7), rng.standard_normal(7)
    np.testing.assert_allclose(transpose_pinv_times(J, t), jt_pinv(J) @ t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dynamically_consistent_transpose_pinv_times(J, M, t), jt_pinv(J, M) @ t,
                               rtol=1e-12, atol=1e-12)
    w = rng.standard_normal(6)  # a torque J^T w in the range of J^T is inverted exactly by both
    np.testing.assert_allclose(transpose_pinv_times(J, J.T @ w), w, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dynamically_consistent_transpose_pinv_times(J, M, J.T @ w), w, rtol=1e-12,
                               atol=1e-12)
    # The Euclidean one is the least-squares inverse: (J^T)# t = argmin |J^T y - t|.
    np.testing.assert_allclose(transpose_pinv_times(J, t), np.linalg.lstsq(J.T, t, rcond=None)[0], rtol=1e-12,
                               atol=1e-12)


def test_transpose_pinvs_reject_singular_matrices():
    rng = np.random.default_rng(0)
    J = rng.standard_normal((6, 7))
    J[5] = 0.0  # lost rank
    t = rng.standard_normal(7)
    with pytest.raises(np.linalg.LinAlgError):
        transpose_pinv_times(J, t)
    with pytest.raises(np.linalg.LinAlgError):
        dynamically_consistent_transpose_pinv_times(J, _random_spd(rng, 7), t)
    with pytest.raises(np.linalg.LinAlgError):
        dynamically_consistent_transpose_pinv_times(rng.standard_normal((6, 7)), np.zeros((7, 7)), t)


# ----------------------------------------------------------------- identities

@settings(max_examples=200)
@given(grasp_geometries())
def test_five_identities(geom):
    p1, p2, po = geom
    W = grasp_matrix(p1, p2, po)
    Wp = grasp_matrix_pinv(p1, p2, po)
    V = internal_force_basis(p1, p2)
    Vd = internal_force_basis_dual(p1, p2, po)
    assert W.shape == (6, 12) and Wp.shape == (12, 6)
    assert V.shape == (12, 6) and Vd.shape == (6, 12)
    _close(W @ Wp, np.eye(6))
    _close(W @ V, np.zeros((6, 6)))
    _close(Vd @ V, np.eye(6))
    _close(Vd @ Wp, np.zeros((6, 6)))
    _close(Wp @ W + V @ Vd, np.eye(12))


@settings(max_examples=200)
@given(grasp_geometries())
def test_derived_dual_equals_closed_form(geom):
    p1, p2, po = geom
    _close(internal_force_basis_dual(p1, p2, po),
           internal_force_basis_dual_closed_form(p1, p2))


@given(grasp_geometries())
def test_basis_is_well_conditioned(geom):
    # [W_pinv V] is unimodular for every geometry: its inverse is [W; V_dual].
    p1, p2, po = geom
    B = np.hstack([grasp_matrix_pinv(p1, p2, po), internal_force_basis(p1, p2)])
    assert np.linalg.det(B) == pytest.approx(1.0, abs=1e-9)
    _close(np.linalg.inv(B),
           np.vstack([grasp_matrix(p1, p2, po),
                      internal_force_basis_dual_closed_form(p1, p2)]))


def test_pinv_is_not_moore_penrose():
    p1, p2, po = np.array([0.3, 0.1, 0.5]), np.array([-0.2, 0.4, 0.6]), np.array([0.2, 0.0, 0.4])
    W = grasp_matrix(p1, p2, po)
    assert not np.allclose(grasp_matrix_pinv(p1, p2, po), np.linalg.pinv(W))


# ------------------------------------------------ physics, independent of code

@given(grasp_geometries(), arrays(np.float64, 6, elements=_value))
def test_nonsqueezing_distribution_gives_equal_halves(geom, h_ext):
    p1, p2, po = geom
    g = GraspGeometry.from_points(p1, p2, po)
    h = g.W_pinv @ h_ext
    f1, mu1, f2, mu2 = _split(h)
    _close(f1, h_ext[:3] / 2, 10)
    _close(f2, h_ext[:3] / 2, 10)
    # Each hand's wrench, referred to p_o, is half of h_ext.
    _close(mu1 + np.cross(p1 - po, f1), h_ext[3:] / 2, 10)
    _close(mu2 + np.cross(p2 - po, f2), h_ext[3:] / 2, 10)
    _close(g.h_int(h), np.zeros(6), 10)
    _close(g.h_ext(h), h_ext, 10)


@given(grasp_geometries(), st.floats(-10.0, 10.0, allow_nan=False))
def test_pure_squeeze(geom, s):
    p1, p2, po = geom
    g = GraspGeometry.from_points(p1, p2, po)
    d = (p2 - p1) / np.linalg.norm(p2 - p1)
    f1, f2 = s * d, -s * d
    h = np.concatenate([f1, np.zeros(3), f2, np.zeros(3)])
    _close(g.h_ext(h), np.zeros(6), 10)
    h_int = g.h_int(h)
    _close(h_int[:3], (f1 - f2) / 2, 10)
    _close(h_int[:3], s * d, 10)
    _close(h_int[3:], np.zeros(3), 10)
    # A pure squeeze is rebuilt from its internal part alone.
    _close(g.compose(np.zeros(6), h_int), h, 10)


@settings(max_examples=200)
@given(grasp_geometries(), arrays(np.float64, 12, elements=_value))
def test_external_wrench_matches_physical_definition(geom, h):
    p1, p2, po = geom
    f1, mu1, f2, mu2 = _split(h)
    force = f1 + f2
    moment = mu1 + np.cross(p1 - po, f1) + mu2 + np.cross(p2 - po, f2)
    expected = np.concatenate([force, moment])
    _close(external_wrench(h, grasp_matrix(p1, p2, po)), expected, 10)
    _close(GraspGeometry.from_points(p1, p2, po).h_ext(h), expected, 10)


@settings(max_examples=200)
@given(grasp_geometries(), arrays(np.float64, 12, elements=_value))
def test_decompose_then_compose_roundtrip(geom, h):
    p1, p2, po = geom
    g = GraspGeometry.from_points(p1, p2, po)
    _close(g.compose(g.h_ext(h), g.h_int(h)), h, 10)
    _close(internal_wrench(h, g.V_dual), g.h_int(h), 10)


@given(grasp_geometries(), arrays(np.float64, 6, elements=_value))
def test_transpose_maps_object_twist_to_grasp_point_twists(geom, v_o):
    # (3.36): a tight grasp gives v_i = [pdot_o + omega x r_i; omega] = (W^T v_o)_i.
    p1, p2, po = geom
    v = grasp_matrix(p1, p2, po).T @ v_o
    pdot, omega = v_o[:3], v_o[3:]
    expected = np.concatenate([pdot + np.cross(omega, p1 - po), omega,
                               pdot + np.cross(omega, p2 - po), omega])
    _close(v, expected, 10)


@given(grasp_geometries(), st.floats(0.1, 20.0))
def test_resting_object(geom, m):
    p1, p2, po = geom
    g_o = np.array([0.0, 0.0, m * G, 0.0, 0.0, 0.0])  # upward, h_ext = g_o at rest
    g = GraspGeometry.from_points(p1, p2, po)
    h = g.W_pinv @ g_o
    f1, mu1, f2, mu2 = _split(h)
    scale = m * G
    _close(f1[2] + f2[2], m * G, scale)
    _close(f1[:2], np.zeros(2), scale)
    _close(f2[:2], np.zeros(2), scale)
    # Moments about the (off-centre) centre of mass balance.
    total_moment = mu1 + np.cross(p1 - po, f1) + mu2 + np.cross(p2 - po, f2)
    _close(total_moment, np.zeros(3), scale)
    _close(g.h_int(h), np.zeros(6), scale)


def test_resting_object_worked_example():
    # Bar along x, hands at x = 0 and x = 1, centre of mass at x = 0.25.
    p1, p2, po = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.25, 0.0, 0.0])
    m = 2.0
    h = grasp_matrix_pinv(p1, p2, po) @ np.array([0, 0, m * G, 0, 0, 0])
    f1, mu1, f2, mu2 = _split(h)
    np.testing.assert_allclose(f1, [0, 0, m * G / 2])
    np.testing.assert_allclose(f2, [0, 0, m * G / 2])
    # r1 = -0.25 x, r2 = 0.75 x; mu_i = -r_i x f_i.
    np.testing.assert_allclose(mu1, -np.cross([-0.25, 0, 0], f1))
    np.testing.assert_allclose(mu2, -np.cross([0.75, 0, 0], f2))
    np.testing.assert_allclose(mu1 + mu2 + np.cross(p1 - po, f1) + np.cross(p2 - po, f2),
                               np.zeros(3), atol=1e-12)


def test_geometry_is_read_only():
    g = GraspGeometry.from_points([0, 0, 0], [1, 0, 0], [0.3, 0.1, 0])
    with pytest.raises(ValueError):
        g.W[0, 0] = 5.0
    with pytest.raises(AttributeError):
        g.W = np.zeros((6, 12))


# ----------------------------------------------------------------- bad inputs

_GOOD = (np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.3, 0.1, 0.0]))


@pytest.mark.parametrize("index, name", [(0, "p_W1"), (1, "p_W2"), (2, "p_Wo")])
@pytest.mark.parametrize("bad", [np.zeros(2), np.zeros((3, 1)), np.array([0.0, np.nan, 0.0]),
                                 np.array([np.inf, 0.0, 0.0])])
def test_bad_points_raise(index, name, bad):
    args = list(_GOOD)
    args[index] = bad
    with pytest.raises(ValueError, match=name):
        grasp_matrix(*args)
    with pytest.raises(ValueError, match=name):
        grasp_matrix_pinv(*args)
    with pytest.raises(ValueError, match=name):
        internal_force_basis_dual(*args)
    with pytest.raises(ValueError, match=name):
        GraspGeometry.from_points(*args)
    if index < 2:
        with pytest.raises(ValueError, match=name):
            internal_force_basis(*args[:2])
        with pytest.raises(ValueError, match=name):
            internal_force_basis_dual_closed_form(*args[:2])


@pytest.mark.parametrize("offset", [0.0, 1e-10])
def test_coincident_grasp_points_raise(offset):
    p1 = np.array([0.2, -0.1, 0.4])
    p2 = p1 + offset
    for call in (lambda: grasp_matrix(p1, p2, np.zeros(3)),
                 lambda: grasp_matrix_pinv(p1, p2, np.zeros(3)),
                 lambda: internal_force_basis(p1, p2),
                 lambda: internal_force_basis_dual(p1, p2, np.zeros(3)),
                 lambda: internal_force_basis_dual_closed_form(p1, p2),
                 lambda: GraspGeometry.from_points(p1, p2, np.zeros(3))):
        with pytest.raises(ValueError, match="degenerate grasp: p_W1 and p_W2 coincide"):
            call()


def test_wrench_shape_errors_name_argument():
    g = GraspGeometry.from_points(*_GOOD)
    with pytest.raises(ValueError, match=r"^h must"):
        g.h_ext(np.zeros(6))
    with pytest.raises(ValueError, match=r"^W must"):
        external_wrench(np.zeros(12), np.zeros((6, 6)))
    with pytest.raises(ValueError, match="V_dual"):
        internal_wrench(np.zeros(12), np.zeros((12, 6)))
    with pytest.raises(ValueError, match="h_int"):
        g.compose(np.zeros(6), np.zeros(12))
    with pytest.raises(ValueError, match="h_ext"):
        g.compose(np.full(6, np.nan), np.zeros(6))
