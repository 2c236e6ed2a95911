"""Element-level checks of the two planar ANCF elements.

Derivations come from the on-disk cache (the first run derives and stores them).
"""

from __future__ import annotations

import math
import pickle
import subprocess
import sys

import numpy as np
import pytest

from pyomo_ancf.ancf import BerzeriShabanaBeam, NotDerivedError, OmarShabanaBeam
from pyomo_ancf.native import cache as _cache

RNG = np.random.default_rng(12345)


@pytest.fixture(scope="module")
def bs():
    return BerzeriShabanaBeam().derive()


@pytest.fixture(scope="module", params=["plane_stress", "centerline"])
def os_el(request):
    return OmarShabanaBeam(poisson=request.param).derive()


def bs_params(el, l=0.7):
    return el.parameter_vector(l=l, rhoA=2.0, EA=300.0, EI=3.0)


def os_params(el, l=0.5, h=0.02):
    return el.parameter_vector(l=l, h=h, w=0.002, rho=1300.0, E=3e9, nu=0.3)


def rigid_motion(el, q, angle, shift):
    """Rotate every nodal vector by ``angle`` and translate positions by ``shift``."""
    R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    out = q.copy()
    nn = el.n_node_dofs
    for node in range(2):
        for v in range(nn // 2):
            i = node * nn + 2 * v
            out[i : i + 2] = R @ q[i : i + 2] + (shift if v == 0 else 0.0)
    return out


def deformed(el, l, scale=0.05):
    q0 = el.reference_coordinates(l, start=(0.3, -0.2), angle=0.4)
    return q0 + scale * RNG.standard_normal(el.n_dofs)


# -- derivation and cache -------------------------------------------------------------------------


def test_symbolic_quantities_do_not_exist_before_derivation():
    el = OmarShabanaBeam(poisson="plane_stress")
    assert not el.is_derived
    with pytest.raises(NotDerivedError, match="does not exist yet"):
        el.expression("K")
    el.derive()
    assert el.is_derived
    assert el.expression("K").shape == (12, 12)
    with pytest.raises(KeyError, match="no symbolic quantity 'curvature'"):
        el.expression("curvature")


def test_berzeri_shabana_has_no_stress_output(bs):
    with pytest.raises(KeyError, match="no generated function 'stress'"):
        bs.function("stress")


def test_warm_cache_is_only_loaded_in_a_fresh_interpreter():
    # The fixture above made sure the cache is warm; a new process must only load it: the
    # derivation and the code generation are made to fail there, so using either fails the test.
    code = "\n".join([
        "from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam",
        "from pyomo_ancf.ancf.element import PlanarElement",
        "def refuse(*a, **k):",
        "    raise AssertionError('derived or generated although the cache is warm')",
        "PlanarElement._derive_all = refuse",
        "PlanarElement._generate = refuse",
        "els = [BerzeriShabanaBeam().derive(), OmarShabanaBeam().derive()]",
        "assert all(e.loaded_from_cache for e in els)",
        "print('loaded')",
    ])
    BerzeriShabanaBeam().derive()
    OmarShabanaBeam().derive()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "loaded", out.stderr[-2000:]


def test_cache_key_depends_on_type_options_and_version(monkeypatch):
    a = _cache.cache_key("omar_shabana", {"poisson": "centerline"})
    assert a != _cache.cache_key("omar_shabana", {"poisson": "plane_stress"})
    assert a != _cache.cache_key("berzeri_shabana", {"poisson": "centerline"})
    monkeypatch.setattr(_cache, "CODE_VERSION", _cache.CODE_VERSION + "x")
    assert a != _cache.cache_key("omar_shabana", {"poisson": "centerline"})


def test_cache_directory_from_environment_and_atomic_store(tmp_path, monkeypatch):
    monkeypatch.setenv("PYOMO_ANCF_CACHE", str(tmp_path / "c"))
    assert _cache.cache_dir() == tmp_path / "c"
    _cache.store("stem", "code", {"a": 1})
    assert _cache.load("stem", "code") == {"a": 1}
    # the entry and its manifest, no temporary files are left behind
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["stem.code.pkl", "stem.code.pkl.manifest.json"]
    # a truncated entry is a miss, not a crash
    (tmp_path / "c" / "stem.code.pkl").write_bytes(pickle.dumps({"a": 1})[:5])
    assert _cache.load("stem", "code") is None


def test_bad_quadrature_options_are_refused():
    with pytest.raises(ValueError, match="axial_order.*0"):
        BerzeriShabanaBeam(axial_order=0)
    with pytest.raises(ValueError, match="poisson.*'reduced'"):
        OmarShabanaBeam(poisson="reduced")


# -- mass, gravity --------------------------------------------------------------------------------


def translation(el, axis):
    t = np.zeros(el.n_dofs)
    for node in range(2):
        t[node * el.n_node_dofs + axis] = 1.0
    return t


def test_mass_matrix_is_symmetric_positive_and_translates_with_element_mass(bs, os_el):
    for el, p, m in ((bs, bs_params(bs), 2.0 * 0.7), (os_el, os_params(os_el), 1300 * 0.5 * 0.02 * 0.002)):
        M = el.mass_matrix(p)
        assert np.allclose(M, M.T, rtol=0, atol=1e-15 * abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 0
        for axis in (0, 1):
            t = translation(el, axis)
            assert t @ M @ t == pytest.approx(m, rel=1e-13)
        assert el.evaluate("mass", p)["m"][0] == pytest.approx(m, rel=1e-14)


def test_mass_matrix_does_not_depend_on_the_state(bs):
    # The generated mass function takes no coordinates at all.
    fn, _ = bs.function("mass")
    assert fn.__code__.co_varnames[: fn.__code__.co_argcount] == ("p", "wrap")


def test_omar_shabana_gravity_matches_thesis_eq_4_41(os_el):
    l, h, w, rho = 0.5, 0.02, 0.002, 1300.0
    p = os_params(os_el, l, h)
    g = 9.81
    Qg = os_el.evaluate("mass", p)["Ng"] @ np.array([0.0, -g])
    m = rho * l * h * w
    expected = -m * g * np.array([0, 0.5, 0, l / 12, 0, 0, 0, 0.5, 0, -l / 12, 0, 0])
    assert np.allclose(Qg, expected, rtol=1e-13, atol=1e-18)


# -- elastic forces ---------------------------------------------------------------------------------


def test_undeformed_and_rigidly_moved_elements_carry_no_elastic_force(bs, os_el):
    for el, p, l in ((bs, bs_params(bs), 0.7), (os_el, os_params(os_el), 0.5)):
        q0 = el.reference_coordinates(l)
        K = el.stiffness(q0, p)
        scale = abs(K).max() * 1e-13
        assert abs(el.elastic_force(q0, p)).max() < scale
        for angle, shift in ((0.3, (1.0, -2.0)), (-2.5, (0.0, 0.4)), (math.pi, (3.0, 3.0))):
            qr = rigid_motion(el, q0, angle, np.array(shift))
            assert abs(el.elastic_force(qr, p)).max() < scale
            assert abs(el.strain_energy(qr, p)) < scale * 1e-2


def taylor_remainders(f, J, x, dx, hs):
    return np.array([np.linalg.norm(f(x + h * dx) - f(x) - h * J @ dx) for h in hs])


def assert_second_order(rem, hs):
    rates = np.log(rem[:-1] / rem[1:]) / np.log(hs[:-1] / hs[1:])
    assert np.all(rates > 1.8), rates


def test_stiffness_is_the_exact_derivative_of_the_elastic_force(bs, os_el):
    hs = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    for el, p, l in ((bs, bs_params(bs), 0.7), (os_el, os_params(os_el), 0.5)):
        q = deformed(el, l)
        K = el.stiffness(q, p)
        dq = RNG.standard_normal(el.n_dofs)
        rem = taylor_remainders(lambda z, el=el, p=p: el.elastic_force(z, p), K, q, dq, hs)
        assert_second_order(rem, hs)
        # and the force is the gradient of the energy: central differences
        e = 1e-6
        Qfd = np.array(
            [(el.strain_energy(q + e * d, p) - el.strain_energy(q - e * d, p)) / (2 * e) for d in np.eye(el.n_dofs)]
        )
        assert np.allclose(Qfd, el.elastic_force(q, p), rtol=1e-6, atol=1e-7 * abs(Qfd).max())


def test_design_sensitivities_match_finite_differences(bs, os_el):
    for el, p, l in ((bs, bs_params(bs), 0.7), (os_el, os_params(os_el), 0.5)):
        q = deformed(el, l, 0.02)
        Qp = el.evaluate("elastic_p", q, p)["Qe_p"]
        mp = el.evaluate("mass_p", p)
        for k in range(el.n_parameters):
            e = 1e-6 * p[k]
            dp = np.zeros_like(p)
            dp[k] = e
            fd = (el.elastic_force(q, p + dp) - el.elastic_force(q, p - dp)) / (2 * e)
            assert np.allclose(Qp[:, k], fd, rtol=1e-5, atol=1e-6 * abs(Qp).max() + 1e-300), el.parameter_names[k]
            fdM = (el.mass_matrix(p + dp) - el.mass_matrix(p - dp)) / (2 * e)
            assert np.allclose(mp["M_p"][k], fdM, rtol=1e-6, atol=1e-9 * abs(el.mass_matrix(p)).max())


def test_axial_gauss_order_five_is_exact(bs):
    # eps^2 is a degree-8 polynomial; 5 points integrate it exactly, so more points change nothing.
    q = deformed(bs, 0.7, 0.2)
    p = bs.parameter_vector(l=0.7, rhoA=1.0, EA=300.0, EI=0.0)
    hi = BerzeriShabanaBeam(axial_order=8)
    try:
        hi.derive()
        assert hi.strain_energy(q, p) == pytest.approx(bs.strain_energy(q, p), rel=1e-12)
    finally:
        pass


# -- rotation of the cross-section --------------------------------------------------------------------


def test_rotation_gradient_and_its_derivative(bs, os_el):
    for el, l in ((bs, 0.7), (os_el, 0.5)):
        q = deformed(el, l, 0.1)
        c = el.evaluate("rotation", q)["c"]
        cq = el.evaluate("rotation_q", q)["c_q"]
        e = 1e-6
        for node in range(2):
            fd = np.array(
                [
                    (el.rotation_angle(q + e * d, node) - el.rotation_angle(q - e * d, node)) / (2 * e)
                    for d in np.eye(el.n_dofs)
                ]
            )
            assert np.allclose(c[node], fd, atol=1e-8)
            fdq = np.array(
                [
                    (el.evaluate("rotation", q + e * d)["c"][node] - el.evaluate("rotation", q - e * d)["c"][node])
                    / (2 * e)
                    for d in np.eye(el.n_dofs)
                ]
            ).T
            assert np.allclose(cq[node], fdq, atol=1e-7)
        # angle of the undeformed element equals its axis angle
        q0 = el.reference_coordinates(l, angle=0.9)
        assert el.rotation_angle(q0, 0) == pytest.approx(0.9, abs=1e-15)


def test_omar_shabana_rotation_gradient_is_thesis_eq_4_49_up_to_the_angle_sign(os_el):
    # Eq. 4.49 as printed is the gradient of the clockwise angle; the package uses the
    # counterclockwise angle of eq. 4.45 (checked against atan2 above), so c = -(eq. 4.49).
    q = deformed(os_el, 0.5, 0.1)
    c = os_el.evaluate("rotation", q)["c"][0]
    eq_4_49 = np.zeros(12)
    eq_4_49[4], eq_4_49[5] = q[5], -q[4]
    assert np.allclose(c, -eq_4_49 / (q[4] ** 2 + q[5] ** 2), rtol=1e-14)


# -- stress output ----------------------------------------------------------------------------------------


def test_uniaxial_stretch_gives_von_mises_equal_to_axial_stress():
    # Stretch along the axis with the transverse stretch that makes S_yy = 0:
    # then sigma_V = S_xx, and S_xx = E * E_xx (plane stress, uniaxial).
    E, nu, l = 3e9, 0.3, 0.5
    for variant in ("plane_stress", "centerline"):
        el = OmarShabanaBeam(poisson=variant)
        p = el.parameter_vector(l=l, h=0.02, w=0.002, rho=1300.0, E=E, nu=nu)
        lam = 1.001
        Exx = (lam**2 - 1) / 2
        Eyy = -nu * Exx
        mu = math.sqrt(1 + 2 * Eyy)
        q = np.array([0, 0, lam, 0, 0, mu, lam * l, 0, lam, 0, 0, mu])
        out = el.evaluate("stress", q, p, (0.3, 0.5))
        Sxx, Syy, Sxy = out["stress"]
        assert abs(Syy) < 1e-9 * abs(Sxx)
        assert Sxx == pytest.approx(E * Exx, rel=1e-12)
        assert out["vm"][0] == pytest.approx(E * Exx, rel=1e-12)


def test_von_mises_gradients_match_finite_differences(os_el):
    p = os_params(os_el)
    q = deformed(os_el, 0.5, 0.01)
    marker = (0.0, 0.5)
    r = os_el.evaluate("stress_grad", q, p, marker)
    e = 1e-7
    fd = np.array(
        [(os_el.von_mises(q + e * d, p, marker) - os_el.von_mises(q - e * d, p, marker)) / (2 * e) for d in np.eye(12)]
    )
    assert np.allclose(r["vm_q"], fd, rtol=1e-6, atol=1e-6 * abs(fd).max())
    for k in range(6):
        dp = np.zeros(6)
        dp[k] = 1e-6 * p[k]
        fdp = (os_el.von_mises(q, p + dp, marker) - os_el.von_mises(q, p - dp, marker)) / (2 * dp[k])
        assert r["vm_p"][k] == pytest.approx(fdp, rel=1e-5, abs=1e-6 * abs(r["vm"][0]) / p[k])


def test_vectorized_evaluation_equals_elementwise(os_el):
    p = os_params(os_el)
    Q = np.stack([deformed(os_el, 0.5, 0.02) for _ in range(7)], axis=1)  # (12, 7)
    K = os_el.evaluate("elastic_q", Q, p)["K"]
    assert K.shape == (12, 12, 7)
    for n in range(7):
        assert np.array_equal(K[:, :, n], os_el.stiffness(Q[:, n], p))
