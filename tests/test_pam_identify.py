"""Inverse MIMO NARX11 identification of the simulated PAM arm (cosim/experiments/pam/): bound, files, ONNX, scenario d."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _pam_track import track
from cosim.experiments import pam
from cosim.identification import metrics
from cosim.identification.narx import NARX
from cosim.identification.onnx import load_onnx

#: Validation bound of the default pipeline (back-propagation, seed 001 protocol, default noise, PRBS seed 0):
#: minimum SNR per voltage channel one-step and free-run [dB], maximum scaled one-step MSSE. Over PRBS
#: seeds 0-4 the pipeline measured one-step SNR 30.0-31.2 dB (u1) and 31.5-37.8 dB (u2), free-run
#: 25.5-28.0 dB and 28.9-36.4 dB, scaled one-step MSSE 0.032-0.066; the bound leaves a margin below.
VALIDATION_BOUND = {"snr_one_step_db": 28.0, "snr_free_run_db": 22.0, "msse_scaled_one_step": 0.1}


@pytest.fixture(scope="module")
def experiment():
    return pam.run_experiment(seed=0)


@pytest.fixture(scope="module")
def result(experiment):
    return pam.identify(experiment, compare=False)


@pytest.fixture(scope="module")
def written(result, experiment, tmp_path_factory):
    out = tmp_path_factory.mktemp("pam_id")
    experiment.save(out)
    pam.write_report(result, out, experiment)
    return out


def test_experiment_follows_the_papers_protocol(experiment):
    assert experiment.t[0] == 0.0 and experiment.t[-1] == pytest.approx(80.0 - pam.SAMPLING_PERIOD)
    np.testing.assert_array_equal(experiment.t, pam.SAMPLING_PERIOD * np.arange(len(experiment.t)))
    assert set(np.unique(experiment.u[:, 0])) == {4.4, 5.6}
    assert set(np.unique(experiment.u[:, 1])) == {4.5, 5.5}
    # the sensors see the excitation: both joints move, the pad is touched, and noise is on
    assert np.ptp(experiment.y_true[:, 0]) > 0.1 and np.ptp(experiment.y_true[:, 1]) > 0.1
    assert experiment.y_true[:, 2].max() > 0.5
    noise = experiment.y[:, :3] - experiment.y_true[:, :3]
    np.testing.assert_allclose(noise.std(axis=0), [5e-4, 5e-4, 0.05], rtol=0.15)


def test_noise_free_experiment_records_the_plant_outputs():
    clean = pam.run_experiment(seed=0, duration=10.0, noise=None)
    np.testing.assert_array_equal(clean.y, clean.y_true)


def test_the_network_has_the_structure_of_fig_8_and_table_2(result):
    model = result.model
    assert model.n_weights_ == 57
    assert model.weights_["W1"].shape == (5, 8) and model.weights_["W2"].shape == (2, 5)
    assert model.activation == "tanh"
    # Table 2 input index j = 1..8: y1(k), y2(k), yF(k), their k-1 values, u1(k-1), u2(k-1)
    assert model.spec_.input_columns == [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1)]
    assert model.spec_.output_columns == [(0, 1), (1, 1)]
    assert len(model.loss_curve_) == 100  # 100 back-propagation iterations
    # the MSSE converges as in Fig. 10; the adaptive rule (traingdx) keeps a step that raises it by at most 4 %
    curve = np.asarray(model.loss_curve_)
    assert curve[-1] < 0.25 * curve[0] and curve[-1] < curve[50]
    assert np.all(curve[1:] <= 1.04 * curve[:-1])


def test_validation_error_is_within_the_documented_bound(result):
    bound = VALIDATION_BOUND
    v = result.scores["validation"]
    assert np.all(v["one_step"].snr_db > bound["snr_one_step_db"])
    assert np.all(v["free_run"].snr_db > bound["snr_free_run_db"])
    assert result.msse_scaled["validation"]["one_step"] < bound["msse_scaled_one_step"]
    # and the model is far better than the trivial inverse "the voltage stays at 5 V"
    target = result.targets["validation"]
    trivial = metrics.msse(target, np.full_like(target, 5.0))
    assert v["one_step"].msse < 0.1 * trivial


def test_inverse_model_needs_the_sample_that_the_voltage_affects(experiment, result):
    """With the reading at t_k (before u(k) acts), the switches cannot be seen: the model fails."""
    shifted = pam.PAMExperiment(t=experiment.t[1:], u=experiment.u[1:], y=experiment.y[:-1],
                                y_true=experiment.y_true[:-1], meta={})
    blind = pam.identify(shifted, compare=False, train_window=(40.0, 80.0), validation_window=(0.0, 40.0))
    assert np.all(blind.max_error["validation"]["one_step"] > 0.9)  # a whole PRBS step is missed
    assert np.all(blind.scores["validation"]["free_run"].snr_db < result.scores["validation"]["free_run"].snr_db)


def test_files_round_trip(written, experiment, result):
    for name in ("pam_experiment.csv", "pam_experiment.npz", "experiment.json", "model.json", "model.onnx",
                 "report.md", "report.json", "pam_identification.png"):
        assert (written / name).is_file(), name
    back = pam.load_experiment(written)
    np.testing.assert_array_equal(back.u, experiment.u)
    np.testing.assert_array_equal(back.y, experiment.y)
    assert back.meta["prbs"]["seed"] == 0
    model = NARX.load(written / "model.json")
    z_t, z, u = pam.inverse_data(experiment)
    np.testing.assert_array_equal(model.predict(z, u), result.model.predict(z, u))
    # the CSV alone carries the same data
    (csv_only := written / "csv_only").mkdir()
    (csv_only / "pam_experiment.csv").write_bytes((written / "pam_experiment.csv").read_bytes())
    np.testing.assert_allclose(pam.load_experiment(csv_only).y, experiment.y, rtol=1e-15, atol=0)


def test_onnx_model_equals_the_network(written, experiment, result):
    onnx_model = load_onnx(written / "model.onnx", expect=result.model)
    _, z, u = pam.inverse_data(experiment)
    X, _ = result.model.spec_.build(z, u)
    got = onnx_model.predict(X)
    want = result.model.predict(z, u)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert onnx_model.meta["input_names"] == ["y_1", "y_2", "y_F"]
    assert onnx_model.meta["output_names"] == ["u_1", "u_2"]


@pytest.mark.parametrize("version", [2, 3])
def test_narx_fmu_equals_the_network(written, experiment, result, version):
    """The identified model as generated C in NARX_pam2 (delay line = FMU state) predicts like the network."""
    from fmpy.validation import validate_fmu

    from _fmu_helpers import narx_one_step

    fmu = written / f"NARX_pam2_fmi{version}.fmu"
    assert validate_fmu(str(fmu)) == []
    _, z, u = pam.inverse_data(experiment)
    got = narx_one_step(fmu, z[:80], u[:80], ["y_1", "y_2", "y_F"], ["u_1", "u_2"], pam.SAMPLING_PERIOD)
    np.testing.assert_allclose(got[result.model.spec_.max_lag:], result.model.predict(z[:80], u[:80]),
                               rtol=1e-11, atol=1e-11)


def test_report_sets_the_figures_beside_the_papers(written, result):
    text = (written / "report.md").read_text()
    assert "0.002659" in text and "< 0.01" in text
    assert "Total number of weighting values = 57" in text
    assert "free-run" in text and "Where and why the figures differ" in text
    summary = json.loads((written / "report.json").read_text())
    assert summary["n_weights"] == 57
    assert summary["validation_one_step"]["msse"] == pytest.approx(result.scores["validation"]["one_step"].msse)
    table = pam.weights_table(result.model)
    assert table.count("\n| ") == 6  # five hidden units and the output-bias row
    assert f"{result.model.weights_['W1'][0, 0]:.5g}" in table


def test_restarts_choose_on_training_error_only(experiment):
    one = pam.identify(experiment, restarts=1, seed=3, compare=False)
    many = pam.identify(experiment, restarts=3, seed=1, compare=False)
    assert one.chosen_seed == 3
    finals = [pam.identify(experiment, restarts=1, seed=s, compare=False).model.loss_curve_[-1] for s in (1, 2, 3)]
    assert many.model.loss_curve_[-1] == pytest.approx(min(finals))


def test_comparison_with_levenberg_marquardt(experiment):
    res = pam.identify(experiment, restarts=1, compare=True)
    lm = res.comparison["lm"]
    assert lm["training_msse_scaled"] < res.model.loss_curve_[-1]  # second order fits the training set better
    assert len(lm["validation_snr_db_free_run"]) == 2


def test_bad_identification_arguments(experiment):
    with pytest.raises(ValueError, match=r"method must be one of \['bp', 'lm'\], got 'sgd'"):
        pam.identify(experiment, method="sgd")
    with pytest.raises(ValueError, match="restarts must be an int >= 1, got 0"):
        pam.identify(experiment, restarts=0)
    short = pam.run_experiment(duration=30.0, noise=None)
    with pytest.raises(ValueError, match=r"the training window \(40.0, 80.0\) s holds only 0 samples"):
        pam.identify(short)
    with pytest.raises(ValueError, match="noise must be a SensorNoise or None"):
        pam.run_experiment(noise=0.1)
    with pytest.raises(ValueError, match=r"SensorNoise.angle must be a finite standard deviation >= 0"):
        pam.SensorNoise(angle=-1.0)


def test_loading_bad_experiments(tmp_path):
    with pytest.raises(FileNotFoundError, match="no PAM experiment in"):
        pam.load_experiment(tmp_path)
    (tmp_path / "pam_experiment.csv").write_text("t [s],u_1 [V]\n0,5\n0.1,5\n")
    with pytest.raises(ValueError, match=r"missing column\(s\)"):
        pam.load_experiment(tmp_path)


# ------------------------------------------------------------------------------------- scenario d


@pytest.fixture(scope="module")
def scenario():
    return pam.scenario_d()


def test_reference_is_reachable(scenario):
    ref = scenario.reference
    sim = scenario.arm.simulate(ref.u_ideal, ref.dt, substeps=20)
    np.testing.assert_allclose(sim.y[:, :3], ref.y_ref, atol=1e-12)


def test_feedforward_from_the_inverse_model_tracks_better_than_none(scenario):
    ref = scenario.reference
    u_ff = scenario.u_ff
    assert u_ff.shape == ref.u_ideal.shape and np.all((u_ff >= 0) & (u_ff <= 10))
    with_ff = scenario.arm.simulate(u_ff, ref.dt, substeps=20).y[:, :2]
    without = scenario.arm.simulate(np.full_like(u_ff, 5.0), ref.dt, substeps=20).y[:, :2]

    def rms(y):
        return np.sqrt(np.mean((y - ref.y_ref[:, :2]) ** 2, axis=0))

    assert np.all(rms(with_ff) < 0.6 * rms(without))
    assert np.all(np.sqrt(np.mean((u_ff - ref.u_ideal) ** 2, axis=0)) < 0.5 * ref.u_ideal.std(axis=0))


def test_feedforward_improves_on_the_pid_alone(scenario):
    ref = scenario.reference
    none = track(scenario.arm, ref, gains=None)
    ff = track(scenario.arm, ref, u_ff=scenario.u_ff, gains=None)
    pid = track(scenario.arm, ref, gains=pam.PID_GAINS)
    both = track(scenario.arm, ref, u_ff=scenario.u_ff, gains=pam.PID_GAINS)
    ideal = track(scenario.arm, ref, u_ff=ref.u_ideal, gains=None)
    np.testing.assert_allclose(ideal.rms, 0.0, atol=1e-12)  # the loop reproduces the reference run
    np.testing.assert_allclose(ff.y, scenario.arm.simulate(scenario.u_ff, ref.dt, substeps=20).y[:, :2])
    assert np.all(pid.rms < 0.5 * none.rms)
    assert np.all(both.rms < 0.7 * pid.rms)
    assert np.all((both.u >= 0) & (both.u <= 10))
    with pytest.raises(ValueError, match=r"u_ff\[0, 0\] \(u_1\) = 11.0 V is outside the valve range"):
        track(scenario.arm, ref, u_ff=np.full((len(ref.t), 2), 11.0), gains=pam.PID_GAINS)


def test_scenario_accepts_a_saved_model(written):
    sc = pam.scenario_d(written, duration=10.0)
    assert sc.model.n_weights_ == 57 and sc.u_ff.shape == (100, 2)
    with pytest.raises(ValueError, match=r"amplitudes\[0\] must be in \[0, 0.6\] V"):
        pam.pam_reference(amplitudes=(0.9, 0.1))
