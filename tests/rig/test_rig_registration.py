"""Registration of digitizer coordinates to the base frame: the least-squares rigid fit."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from br2lab.rig import RegistrationError, RigidTransform, fit_rigid
from br2lab.rig.rigfile import parse_rig


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("n", [3, 4, 8])
def test_exact_points_recover_the_transform(n):
    rng = np.random.default_rng(n)
    rot, t = random_rotation(rng), rng.normal(size=3)
    d = rng.uniform(-0.3, 0.3, size=(n, 3))
    fit = fit_rigid(d, d @ rot.T + t)
    assert np.allclose(fit.rotation, rot, atol=1e-9) and np.allclose(fit.translation_m, t)
    assert fit.rms_m < 1e-9 and fit.n_points == n
    assert np.allclose(fit.inverse().apply(fit.apply(d)), d)


def test_noisy_points_fit_to_within_the_noise():
    rng = np.random.default_rng(7)
    rot, t = random_rotation(rng), np.array([0.4, -0.2, 0.1])
    d = rng.uniform(-0.3, 0.3, size=(12, 3))
    b = d @ rot.T + t + rng.normal(scale=0.0005, size=d.shape)  # 0.5 mm touches
    fit = fit_rigid(d, b)
    assert 0.0002 < fit.rms_m < 0.0015
    probe = np.array([0.1, 0.1, 0.1])
    assert np.linalg.norm(fit.apply(probe) - (rot @ probe + t)) < 0.002


def test_a_mirror_is_never_returned():
    d = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    b = d * [1, 1, -1]  # a reflection fits these exactly; a rotation cannot
    fit = fit_rigid(d, b)
    assert np.linalg.det(np.asarray(fit.rotation)) == pytest.approx(1.0)
    assert fit.rms_m > 0.1


@pytest.mark.parametrize("d, b, match", [
    ([[0, 0, 0], [1, 0, 0]], [[0, 0, 0], [1, 0, 0]], "at least 3"),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], "collinear"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0]], "shapes"),
    ([[0, 0, 0], [1, 0, 0], [0, math.nan, 0]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "finite"),
])
def test_bad_reference_points_are_refused(d, b, match):
    with pytest.raises(RegistrationError, match=match):
        fit_rigid(d, b)


def test_registration_is_stored_in_the_rig_file():
    rng = np.random.default_rng(1)
    rot = random_rotation(rng)
    d = rng.uniform(-0.3, 0.3, size=(5, 3))
    fit = fit_rigid(d, d @ rot.T + [0.1, 0.2, 0.3])
    rig = parse_rig(tomllib.loads(fit.to_toml()))
    assert np.allclose(rig.registration.rotation, fit.rotation, atol=1e-8)
    assert rig.registration.n_points == 5
    with pytest.raises(ValueError, match="proper rotation"):
        RigidTransform(((1, 0, 0), (0, 1, 0), (0, 0, -1)))
