"""Screws against hand derivations: a force's power on a rotation twist is the moment of the force about the
rotation's axis, point velocities of rotation and translation twists, and a wrench re-expressed in another frame is
the same force line there (and keeps its power on the re-expressed twist)."""

import numpy as np

from conftest import random_rotation
from planner.model import screws as sc


def test_power_of_a_force_on_a_rotation_is_its_moment_about_the_axis():
    rng = np.random.default_rng(3)
    for _ in range(20):
        s = rng.normal(size=3)
        s /= np.linalg.norm(s)
        s0, d, p = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        d /= np.linalg.norm(d)
        power = sc.reciprocal_product(sc.rotation_twist(s, s0), sc.force_wrench(d, p))
        assert np.isclose(power, s @ np.cross(p - s0, d), atol=1e-12)  # the moment of the force about the axis
        # a translation twist: the power is the force's component along it; a pure moment's power, its axis on S
        assert np.isclose(sc.reciprocal_product(sc.translation_twist(s), sc.force_wrench(d, p)), s @ d, atol=1e-12)
        assert np.isclose(sc.reciprocal_product(sc.rotation_twist(s, s0), sc.moment_wrench(d)), s @ d, atol=1e-12)
        # a force through a point of the axis, or along it, does no work on the rotation
        assert np.isclose(sc.reciprocal_product(sc.rotation_twist(s, s0), sc.force_wrench(d, s0)), 0.0, atol=1e-12)
        assert np.isclose(sc.reciprocal_product(sc.rotation_twist(s, s0), sc.force_wrench(s, p)), 0.0, atol=1e-12)


def test_point_velocities_of_rotation_and_translation_twists():
    rng = np.random.default_rng(4)
    for _ in range(20):
        s, s0, x, w, v = (rng.normal(size=3) for _ in range(5))
        assert np.allclose(sc.point_velocity(sc.rotation_twist(s, s0), x), np.cross(s, x - s0), atol=1e-12)
        assert np.allclose(sc.point_velocity(sc.translation_twist(s), x), s, atol=1e-15)
        assert np.allclose(sc.point_velocity(sc.twist(w, v), x), v + np.cross(w, x), atol=1e-12)
        assert np.allclose(sc.point_velocity(sc.rotation_twist(s, s0), s0), 0.0, atol=1e-12)  # the axis stays


def test_a_wrench_in_another_frame_is_the_same_force_line_and_keeps_its_power():
    rng = np.random.default_rng(5)
    for _ in range(20):
        r, t = random_rotation(rng), rng.normal(size=3)
        d, p = rng.normal(size=3), rng.normal(size=3)
        d /= np.linalg.norm(d)
        got = sc.transform_wrench(sc.force_wrench(d, p), r, t)
        assert np.allclose(got, sc.force_wrench(r @ d, t + r @ p), atol=1e-12)  # x_B = t + R x_A
        m = rng.normal(size=3)
        assert np.allclose(sc.transform_wrench(sc.moment_wrench(m), r, t), sc.moment_wrench(r @ m), atol=1e-12)
        # the power on a rotation twist about a line, the line carried to frame B with it
        s, s0 = rng.normal(size=3), rng.normal(size=3)
        before = sc.reciprocal_product(sc.rotation_twist(s, s0), sc.force_wrench(d, p))
        after = sc.reciprocal_product(sc.rotation_twist(r @ s, t + r @ s0), got)
        assert np.isclose(before, after, atol=1e-12)
