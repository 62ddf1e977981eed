"""The fast (generated scalar right-hand side) paths against the equations and the reference."""

from dataclasses import replace

import numpy as np
import pytest

from pipeline.muscle import cycling as C, params as P, quadriceps as Q


@pytest.mark.parametrize("kind", ["delp", "sarcomere"])
@pytest.mark.parametrize("scale_a", [False, True])
def test_scalar_rhs_equals_force_chain(kind, scale_a):
    # every branch: shortening, lengthening below and above the linear continuation, slack tendon
    p = P.default_quadriceps()
    hill = replace(p.hill, a_scales_with_length=scale_a)
    mtus = [p.vastus, p.rectus, p.vastus, p.rectus, p.vastus, p.rectus]
    batch = Q.MTUBatch.from_params(mtus, hill, kind)
    rng = np.random.default_rng(1)
    for _ in range(20):
        l_f = batch.l_fo * rng.uniform(0.55, 1.45, 6)
        l_mt = l_f * np.cos(batch.alpha0) + batch.l_ts * (1 + rng.uniform(-0.01, 0.05, 6))
        act = rng.uniform(0.01, 1.0, 6)
        rhs = Q.compile_scalar_rhs(batch, "", [repr(float(x)) for x in l_mt], [repr(float(a)) for a in act])
        want = Q.mtu_state(batch, l_f, l_mt, act)["velocity"]
        # Delp: the numpy chain evaluates the same spline; sarcomere: the same piecewise line
        assert np.allclose(rhs(l_f, 0.0), want, rtol=1e-12, atol=1e-12)


def test_time_scaled_scalar_rhs():
    p = P.default_quadriceps()
    batch = Q.MTUBatch.from_params(p.mtus, p.hill)
    l_mt = [0.30, 0.49]
    ts = np.array([0.5, 2.0])
    rhs = Q.compile_scalar_rhs(batch, "", [repr(x) for x in l_mt], ["1.0", "1.0"], time_scale=ts)
    l_f = batch.l_fo * 0.9
    assert np.allclose(rhs(l_f, 0.3), ts * Q.mtu_state(batch, l_f, np.array(l_mt), 1.0)["velocity"], rtol=1e-12)


def test_isokinetic_scalar_path_matches_reference():
    p = P.default_quadriceps()
    fast = Q.isokinetic_batch(p, [60.0, 240.0], duration_s=1.0, n_out=21)
    ref = Q.isokinetic_batch(p, [60.0, 240.0], duration_s=1.0, n_out=21, method="reference")
    assert np.abs(fast["torque_nm"] - ref["torque_nm"]).max() < 2e-3      # of ~12 N·m


def test_cycling_scalar_path_matches_numpy_and_reference():
    g = C.CyclingGeometry(0.43, 0.50, 0.145, -0.62, 0.20)
    prm = replace(P.default_cycling(), n_revolutions=1)
    stim = {"quadriceps": (300, 20), "hamstrings": (100, 200)}
    fast = C.simulate_cycling(g, stim, prm, samples_per_rev=36, kernel="scalar")
    slow = C.simulate_cycling(g, stim, prm, samples_per_rev=36, kernel="numpy")
    ref = C.simulate_cycling(g, stim, prm, samples_per_rev=36, method="reference", rtol=1e-8, atol=1e-11)
    scale = ref["crank_torque_nm"].abs().max()
    assert scale > 0.5
    assert np.abs(fast["crank_torque_nm"] - ref["crank_torque_nm"]).max() < 2e-3 * scale
    assert np.abs(fast["crank_torque_nm"] - slow["crank_torque_nm"]).max() < 2e-3 * scale
    # activations are exact (Eq. 4.2.2.4) in both: identical columns
    assert np.allclose(fast["vastus_activation"], slow["vastus_activation"], rtol=0, atol=1e-15)
