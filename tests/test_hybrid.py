"""Regressors with physical meaning and the grey-box model: backward differences, the fold onto pose lags, the hybrid
model (physics + NARX residual), its FMU against the Python model, and the inverse model in the loop."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from cosim.identification.hybrid import HybridModel
from cosim.identification.physical import PhysicalNarx
from symbolic.pgk6 import paper_trajectories
from symbolic.pgk6.hybrid import MotionLayout, difference_weights, validate_hybrid


def test_difference_weights_are_exact_for_polynomials_of_their_degree():
    T = 0.01
    t = -T * np.arange(5)                           # t_k = 0 and the four samples before it
    for n in (2, 3, 4, 5):
        coef = np.random.default_rng(n).normal(size=n)          # a polynomial of degree n - 1
        p = np.polynomial.Polynomial(coef)
        for order in range(1, min(n, 3)):
            w = difference_weights(n, order, T)
            np.testing.assert_allclose(w @ p(t[:n]), p.deriv(order)(0.0), rtol=1e-8, atol=1e-8)
    with pytest.raises(ValueError, match="a derivative of order 2 needs n_samples >= 3, got 2"):
        difference_weights(2, 2, T)
    with pytest.raises(ValueError, match="sample_time must be a finite number > 0 s, got 0"):
        difference_weights(3, 1, 0)


def test_motion_layout_carries_the_trajectory_motion(robot):
    """The pose lags of a paper trajectory carry its analytic velocity and acceleration to second order."""
    tr = paper_trajectories(robot)[2]
    pose, vel, acc = MotionLayout(tr.sampling_time, pose_lags=4).motion(tr.pose)
    np.testing.assert_array_equal(pose, tr.pose[3:])
    np.testing.assert_allclose(vel, tr.vel[3:], rtol=0, atol=3e-3 * np.abs(tr.vel).max())
    np.testing.assert_allclose(acc, tr.acc[3:], rtol=0, atol=3e-2 * np.abs(tr.acc).max())
    # measured velocity as a channel: the velocity is taken as it is, its lags give the acceleration
    lay = MotionLayout(tr.sampling_time, pose_lags=1, velocity_lags=3)
    _, v2, a2 = lay.motion(np.hstack([tr.pose, tr.vel]))
    np.testing.assert_array_equal(v2, tr.vel[2:])
    np.testing.assert_allclose(a2, tr.acc[2:], rtol=0, atol=3e-2 * np.abs(tr.acc).max())
    assert lay.channel_names[6:8] == ("X_dot", "Y_dot") and lay.spec.max_lag == 2


def test_motion_layout_rejects_regressors_without_an_acceleration():
    with pytest.raises(ValueError, match="pose_lags >= 3, got 2"):
        MotionLayout(0.01, pose_lags=2)
    with pytest.raises(ValueError, match="with one velocity lag the acceleration must come from the pose lags"):
        MotionLayout(0.01, pose_lags=1, velocity_lags=1)
    with pytest.raises(ValueError, match="sample_time must be a finite number > 0 s"):
        MotionLayout(-0.01)
    with pytest.raises(ValueError, match=r"channels must have shape \(N > 3, 6\)"):
        MotionLayout(0.01).motion(np.zeros((3, 6)))


@functools.lru_cache(maxsize=None)
def _trained(kind: str):
    from symbolic.pgk6 import Robot

    robot = Robot.default()
    tr = paper_trajectories(robot)[2]
    Qm = robot.inverse_dynamics(tr.pose, tr.vel, tr.acc, payload_mass=3.5)  # a plant 1.5 kg heavier than the model
    lay = MotionLayout(0.01, 4)
    if kind == "narx":
        return robot, tr, Qm, PhysicalNarx(lay, hidden=4, method="lm", max_iter=15, random_state=0).fit(tr.pose, Qm)
    return robot, tr, Qm, HybridModel(robot, lay, hidden=3, method="lm", max_iter=15, random_state=0).fit(tr.pose, Qm)


def test_the_folded_narx_is_the_physical_network_on_pose_lags():
    """fold() is exact: the NARX on pose lags predicts what the network on (pose, vel, acc) predicts."""
    _, tr, Qm, net = _trained("narx")
    d = net.model_.to_dict()
    assert d["input_lags"] == [4] * 6 and d["input_delay"] == [0] * 6 and d["output_lags"] == [0] * 6
    pose, vel, acc = net.layout.motion(tr.pose)
    direct = net.feature_model_.predict(np.hstack([pose, vel, acc]), Qm[3:])
    np.testing.assert_allclose(net.predict(tr.pose), direct, rtol=0, atol=1e-9)
    # and it is a plain NARX: free run equals one-step (no force lags)
    np.testing.assert_allclose(net.model_.predict(tr.pose, Qm, mode="free-run"), net.model_.predict(tr.pose, Qm),
                               rtol=1e-10, atol=0)


def test_the_folded_narx_exports_to_onnx_and_streams_as_any_narx(tmp_path):
    from cosim.identification.onnx import NarxStream, export_onnx, load_onnx

    _, tr, Qm, net = _trained("narx")
    ref = net.predict(tr.pose)
    X, _ = net.model_.spec_.build(tr.pose, Qm)
    # float32 loses about 1e-3 of the forces: the folded first layer takes the backward differences of nearly
    # equal pose samples (weights ~ 1 / T^2), whose cancellation float32 resolves to ~1e-7 of the pose
    for dtype, tol in (("float64", 1e-9), ("float32", 3e-3)):
        path = export_onnx(net.model_, tmp_path / f"m_{dtype}.onnx", dtype=dtype)
        got = load_onnx(path, expect=net.model_).predict(X)
        np.testing.assert_allclose(got, ref, rtol=0, atol=tol * np.abs(ref).max())
    stream = NarxStream(tmp_path / "m_float64.onnx")
    stream.reset(np.tile(tr.pose[0], 3))
    y = np.array([stream.step(tr.pose[k], np.zeros(6)) for k in range(len(tr.t))])
    np.testing.assert_allclose(y[3:], ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_hybrid_learns_what_the_nominal_physics_gets_wrong():
    robot, tr, Qm, hyb = _trained("hybrid")
    err = lambda est: float(np.sqrt(np.mean((Qm[3:] - est) ** 2)))  # noqa: E731
    assert err(hyb.predict(tr.pose)) < 0.05 * err(hyb.physics(tr.pose))
    np.testing.assert_allclose(hyb.predict(tr.pose), hyb.physics(tr.pose) + hyb.residual(tr.pose), rtol=0, atol=1e-12)


def test_hybrid_round_trips_through_its_file_and_refuses_another_robot(tmp_path, robot):
    from symbolic.pgk6 import Robot

    _, tr, _, hyb = _trained("hybrid")
    path = hyb.save(tmp_path / "hybrid.json")
    back = HybridModel.load(path, robot)
    np.testing.assert_array_equal(back.predict(tr.pose), hyb.predict(tr.pose))
    other = Robot(robot.params.with_changes(slider_masses=[1.6] * 6))
    with pytest.raises(ValueError, match="made for robot 'PGK-A' .* not for 'PGK-A'.*another robot's"):
        HybridModel.load(path, other)
    d = hyb.to_dict()
    with pytest.raises(ValueError, match="the residual must be a static map of the 18 physical channels"):
        validate_hybrid(dict(d, residual=dict(d["residual"], input_delay=[1] * 18)))
    with pytest.raises(ValueError, match="payload_mass must be a mass >= 0 kg, got -1"):
        validate_hybrid(dict(d, payload_mass=-1))
    with pytest.raises(ValueError, match="format/version must be 'pgk-cosim-hybrid'/1"):
        validate_hybrid(dict(d, format="narx"))


@pytest.fixture(scope="module")
def hybrid_fmus():
    _, _, _, hyb = _trained("hybrid")
    return hyb.export_fmus("test", fmi_versions=(2, 3))


@pytest.fixture(scope="module")
def hybrid_fmu(hybrid_fmus):
    return hybrid_fmus["HYBRID_test_fmi2"]


def _run_fmu(path, pose, start, params=None):
    from _fmu_helpers import get_real, init, instance, set_real, vrs

    names = [f"pose_{n}" for n in ("X", "Y", "Z", "psi", "phi", "theta")]
    with instance(path) as (fmu, md, _):
        lags = [f"{n}_lag{lag}" for lag in (1, 2, 3) for n in names]
        set_real(fmu, md, vrs(md, lags), list(np.tile(start, 3)))
        for k, v in (params or {}).items():
            set_real(fmu, md, vrs(md, [k]), [v])
        init(fmu, md)
        iv = vrs(md, names)
        ov = vrs(md, [f"Qm_{i}" for i in range(1, 7)] + [f"Qm_model_{i}" for i in range(1, 7)])
        out = []
        for k, p in enumerate(pose):  # the held outputs: y(k) of the inputs at t_k, computed by the doStep from t_k
            set_real(fmu, md, iv, list(p))
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
            out.append(get_real(fmu, md, ov))
    return np.array(out)


@pytest.mark.parametrize("version", [2, 3])
def test_hybrid_fmu_validates_and_predicts_as_the_python_model(hybrid_fmus, version):
    """The generated C of physics + network in one FMU equals the Python hybrid model (physics through the robot's
    compiled C, network through numpy), and its payload parameter changes the physics as the model's would."""
    from fmpy.validation import validate_fmu

    path = hybrid_fmus[f"HYBRID_test_fmi{version}"]
    robot, tr, _, hyb = _trained("hybrid")
    assert validate_fmu(str(path)) == []
    got = _run_fmu(path, tr.pose, tr.pose[0])
    np.testing.assert_allclose(got[3:, :6], hyb.predict(tr.pose), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(got[3:, 6:], hyb.physics(tr.pose), rtol=1e-10, atol=1e-9)
    heavy = _run_fmu(path, tr.pose[:50], tr.pose[0], {"payload_mass": 5.0})
    pose, vel, acc = hyb.layout.motion(tr.pose[:50])
    np.testing.assert_allclose(heavy[3:, 6:], robot.inverse_dynamics(pose, vel, acc, payload_mass=5.0), rtol=1e-10,
                               atol=1e-9)


def test_hybrid_fmu_drops_in_as_a_block_of_the_master(hybrid_fmu):
    """As an FMUBlock at 10 ms fed by the trajectory source, the FMU gives the Python model's forces, one sample
    later (held outputs)."""
    from cosim.runtime.blocks import FMUBlock, TableSource
    from cosim.runtime.system import System

    _, tr, _, hyb = _trained("hybrid")
    start = {f"pose_{n}_lag{lag}": float(tr.pose[0, j]) for lag in (1, 2, 3)
             for j, n in enumerate(("X", "Y", "Z", "psi", "phi", "theta"))}
    blk = FMUBlock(hybrid_fmu, "hyb", ports={"pose": [f"pose_{n}" for n in ("X", "Y", "Z", "psi", "phi", "theta")],
                                             "Qm": [f"Qm_{i}" for i in range(1, 7)]}, parameters=start, rate=10)
    src = TableSource("ref", tr.t, {"pose": tr.pose}, units={"pose": ("m", "m", "m", "rad", "rad", "rad")})
    res = System([src, blk], [("ref.pose", "hyb.pose")]).run(t_end=2.0, h=1e-3, record=["hyb.Qm"])
    got = res["hyb.Qm"][::10]
    # the held outputs: the estimate of sample k (k >= 3, a full delay line) is computed by the doStep from t_k and
    # recorded at t_(k+1), the one-sample delay of every discrete-time FMU of the toolkit
    np.testing.assert_allclose(got[4:201], hyb.predict(tr.pose)[:197], rtol=1e-9, atol=1e-8)


def test_inverse_model_block_in_the_loop_is_the_python_model_and_learns(robot):
    """Frozen, the block fed by a trajectory gives the hybrid model's forces; learning from a plant it mispredicts
    (forces of a heavier payload), its on-line estimates improve."""
    from cosim.identification.adaptive import InverseModelBlock
    from cosim.runtime.blocks import TableSource
    from cosim.runtime.system import System

    _, tr, _, hyb = _trained("hybrid")
    units = ("m", "m", "m", "rad", "rad", "rad")
    frozen = InverseModelBlock("ff", hyb.layout, network=hyb.residual_, physics=(robot, 2.0), rate=10,
                               u0=tr.pose[0])
    src = TableSource("ref", tr.t, {"pose": tr.pose}, units={"pose": units})
    res = System([src, frozen], [("ref.pose", "ff.pose_ref")]).run(t_end=5.0, h=1e-3, record=["ff.y_hat"])
    np.testing.assert_allclose(res["ff.y_hat"][::10][3:501], hyb.predict(tr.pose)[:498], rtol=1e-9, atol=1e-8)

    heavier = robot.inverse_dynamics(tr.pose, tr.vel, tr.acc, payload_mass=5.0)
    learner = InverseModelBlock("ff", hyb.layout, network=hyb.residual_, physics=(robot, 2.0), rate=10,
                                u0=tr.pose[0], learning_rate=0.05)
    src = TableSource("ref", tr.t, {"pose": tr.pose, "Qm": heavier}, units={"pose": units, "Qm": "N"})
    conns = [("ref.pose", "ff.pose_ref"), ("ref.pose", "ff.pose_meas"), ("ref.Qm", "ff.y")]
    for _ in range(2):
        System([src, learner], conns).run(t_end=20.0, h=1e-3)
    err = np.abs(learner.estimates_ - learner.targets_).mean(axis=1)
    n = len(err) // 2
    assert err[n - 200:n].mean() < 0.5 * err[:200].mean()          # the first pass learns
    assert err[-200:].mean() < err[n - 200:n].mean()               # and the second goes on
    with pytest.raises(ValueError, match="learn_from must be one of"):
        InverseModelBlock("ff", hyb.layout, network=hyb.residual_, learn_from="future")
    with pytest.raises(ValueError, match="a fresh network needs feature_range and output_range"):
        InverseModelBlock("ff", hyb.layout)
