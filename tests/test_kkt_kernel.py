"""The compiled terms of the batch's equilibrium equations (planner.model.kkt_kernel) against the numpy form of
planner.model.compliant_kkt (hand-written derivatives) and, through test_compliant_batch's check of kkt against the
CasADi model, against automatic derivatives of the model itself; and the numpy form kept where nothing compiles."""

import os
from dataclasses import replace

import numpy as np
import pytest

from conftest import load_quiet
from planner.graft.compliant_graft import _graft_knee
from planner.model import compiled as comp
from planner.model import compliant_kkt as kkt
from planner.model import kkt_kernel as kk
from planner.model.compliant import CompliantKnee

needs_kernels = pytest.mark.skipif(comp.compiler() is None or bool(os.environ.get(comp.NO_COMPILE_ENV)),
                                   reason="no C compiler on the path, or ACLPLAN_NO_COMPILE set")


def _states(rng, m, nc):
    theta = rng.uniform(-0.2, 1.7, m)
    q = np.column_stack([rng.normal(0, 0.06, (m, 2)), rng.normal(0, 0.004, (m, 3))])
    return theta, q, rng.uniform(0, 150, (m, nc)), rng.uniform(0, 150, m), rng.normal(size=(m, 3)), rng.normal(size=(m, 3))


def _knee(name):
    """The knee at a reference flexion that is not zero, the load point off the tibia's origin, a graft."""
    knee = load_quiet(name)
    knee = replace(knee, reference_flexion=0.2, compliance=replace(knee.compliance, load_point_tibia=(0.012, -0.1, 0.02)))
    return _graft_knee(knee, np.array([1e-3, -0.015, 2e-3]), np.array([-0.027, 0.012, 4e-3]), 171e3, 0.035)


@needs_kernels
@pytest.mark.parametrize("name", ["sancisi2017", "lenhart2015"])  # planes; a concave sphere, a plane and wrapped paths
@pytest.mark.parametrize("with_extra", [True, False])
def test_the_compiled_terms_equal_the_numpy_forms(name, with_extra, monkeypatch):
    """Every output of kkt at random states (slack and taut fibres, both toe and linear ranges, open and loaded
    contacts) is the numpy form's to rounding: the residual, the KKT matrix, the Hessian, gaps, their Jacobian, the
    load point, R, strains, forces, the extra fibre's length and gradient."""
    gk = _knee(name)
    ck = CompliantKnee(gk)
    fixed = kkt.Fixed.of(gk, ck.fibres[:-1])
    rng = np.random.default_rng(3)
    m = 40
    theta, q, lam, load, d, c = _states(rng, m, len(gk.contacts))
    graft = ck.fibres[-1]
    extra = None
    if with_extra:
        extra = kkt.Extra(np.tile(graft.femur, (m, 1)) + rng.normal(0, 2e-3, (m, 3)), np.tile(graft.tibia, (m, 1)),
                          rng.uniform(0.9, 1.1, m) * graft.slack_length, rng.uniform(1e3, 8e3, m))
    compiled = kkt.kkt(fixed, theta, q, lam, load, d, c, extra)
    monkeypatch.setenv(kk.NUMPY_ENV, "1")
    assert kk.terms(fixed, np.zeros((m, 3)), q, lam, np.zeros((m, 3)), c, extra) is None
    numpy = kkt.kkt(fixed, theta, q, lam, load, d, c, extra)
    assert set(compiled) == set(numpy)
    for key, ref in numpy.items():
        scale = np.abs(ref).max()
        np.testing.assert_allclose(compiled[key], ref, rtol=1e-11, atol=1e-12 * scale, err_msg=key)
    strain = numpy["strain"]
    assert np.any(strain < 0) and np.any((strain > 0) & (strain < 0.06)) and np.any(strain > 0.06)  # every range


@needs_kernels
def test_the_compiled_terms_do_not_depend_on_the_knees_numbers_only_on_its_shape():
    """One kernel serves knees of the same fibres' count and contact kinds: a knee whose insertions and contacts are
    moved gives the numpy form's numbers through the same compiled object (the numbers are inputs)."""
    gk = _knee("sancisi2017")
    ck = CompliantKnee(gk)
    fixed = kkt.Fixed.of(gk, ck.fibres)
    moved = replace(fixed, femur=fixed.femur + 1e-3, contacts=tuple(
        replace(con, sphere_centre_femur=con.sphere_centre_femur + 5e-4) for con in fixed.contacts))
    kinds = tuple(con.kind for con in fixed.contacts)
    rng = np.random.default_rng(5)
    theta, q, lam, load, d, c = _states(rng, 7, len(kinds))
    a = kkt.kkt(fixed, theta, q, lam, load, d, c)
    b = kkt.kkt(moved, theta, q, lam, load, d, c)
    assert kk.joint_kernel.cache_info().currsize >= 1
    assert not np.allclose(a["r"], b["r"])
    angles = np.column_stack([-(theta - fixed.theta_ref), q[:, :2]])
    got = kk.terms(moved, angles, q, lam, load[:, None] * d, c)
    ref = kkt._numpy_terms(moved, kkt.Rotations.of(theta, q, fixed.theta_ref), q, lam, load[:, None] * d, c, None)
    for x, y in zip(got[:7], ref[:7]):
        np.testing.assert_allclose(x, y, rtol=1e-11, atol=1e-12 * np.abs(y).max())
    assert kk.joint_kernel(kinds, False) is kk.joint_kernel(kinds, False)


def test_without_a_compiler_the_numpy_form_answers(monkeypatch):
    """ACLPLAN_NO_COMPILE: no kernel, kkt still answers (the numpy form), with the wrapped paths' numpy forms too."""
    monkeypatch.setenv(comp.NO_COMPILE_ENV, "1")
    kk.fibre_kernel.cache_clear()
    kk.joint_kernel.cache_clear()
    try:
        gk = _knee("sancisi2017")
        ck = CompliantKnee(gk)
        fixed = kkt.Fixed.of(gk, ck.fibres)
        rng = np.random.default_rng(1)
        theta, q, lam, load, d, c = _states(rng, 3, 2)
        assert kk.terms(fixed, np.zeros((3, 3)), q, lam, np.zeros((3, 3)), c) is None
        out = kkt.kkt(fixed, theta, q, lam, load, d, c)
        assert np.all(np.isfinite(out["J"]))
    finally:
        kk.fibre_kernel.cache_clear()
        kk.joint_kernel.cache_clear()
