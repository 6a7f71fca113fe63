"""Short runs of the shipped scenarios, with physics-meaningful assertions, and the ``cosim run`` command."""

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from cosim.experiments import run_scenario
from cosim.experiments.pgk6 import ControlOptions, ExcitationOptions, ModelOptions, model_based_control

#: Scenario c cut down to seconds: one excitation segment per design, small networks, 2 s of tracking.
SMALL = ControlOptions(excitation=ExcitationOptions(segments=1, max_iter=2, rounds=1),
                       models=ModelOptions(hidden=5, hybrid_hidden=3, max_iter=8), evaluate_snr=False)


@pytest.fixture(scope="module")
def control_summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("c")
    return out, model_based_control(out, t_end=2.0, options=SMALL, variants=("nominal", "payload"), progress=False)


def test_inverse_dynamics_scenario_reproduces_python_forces(tmp_path):
    s = run_scenario("inverse-dynamics-data", tmp_path, trajectories=[0], t_end=1.0, progress=False)
    tr = s["trajectories"]["trajectory_1"]
    assert tr["samples"] == 101 and tr["max_abs_error_vs_python_N"] < 1e-9 * tr["max_abs_Qm_N"] + 1e-9
    assert (tmp_path / "trajectory_1.csv").is_file() and (tmp_path / "motor_forces.png").is_file()
    assert (tmp_path / "motor_force_error.png").is_file()
    from symbolic.pgk6 import Robot

    assert s["robot"] == Robot.default().params.label and s["robot"] in (tmp_path / "summary.md").read_text()
    assert json.loads((tmp_path / "summary.json").read_text())["trajectories"]["trajectory_1"]["samples"] == 101


def test_computed_torque_with_exact_payload_beats_pd_alone(control_summary):
    _, s = control_summary
    rms = s["rms"]
    assert rms["nominal"]["pd+ct"]["position_m"] < 0.2 * rms["nominal"]["pd"]["position_m"]
    assert rms["nominal"]["pd+ct"]["orientation_rad"] < 0.2 * rms["nominal"]["pd"]["orientation_rad"]


def test_payload_mismatch_degrades_model_free_and_wrong_model_tracking(control_summary):
    _, s = control_summary
    rms = s["rms"]
    # 3 kg more payload: gravity sag grows for PD alone, and the nominal model no longer cancels it; the exact one does
    assert rms["payload"]["pd"]["position_m"] > rms["nominal"]["pd"]["position_m"]
    assert rms["payload"]["pd+ct-nominal"]["position_m"] > 10 * rms["nominal"]["pd+ct-nominal"]["position_m"]
    assert rms["payload"]["pd+ct"]["position_m"] < 0.1 * rms["payload"]["pd+ct-nominal"]["position_m"]
    np.testing.assert_allclose(rms["nominal"]["pd+ct"]["position_m"], rms["nominal"]["pd+ct-nominal"]["position_m"],
                               rtol=1e-12)                      # in the nominal variant the two models are the same
    for v in rms.values():
        for c in v.values():
            assert np.isfinite(c["position_m"]) and np.isfinite(c["orientation_rad"])


def test_control_scenario_writes_its_files(control_summary):
    out, s = control_summary
    for name in ("summary.json", "summary.md", "tracking_error.png", "tracking_rms.png", "nominal/model.onnx",
                 "nominal/narx.json", "nominal/narx_physical.json", "nominal/hybrid.json", "nominal/pd.csv",
                 "payload/pd_narx.csv", "payload/pd_ct-nominal.csv", "payload/pd_hybrid.csv",
                 "payload/pd_narx-onnx.csv"):
        assert (out / name).is_file(), name
    md = (out / "summary.md").read_text()
    assert "| nominal |" in md and "| payload |" in md and "Targets (computed from the runs above)" in md
    assert set(s["runs"]["nominal/pd+hybrid"]["us_per_step_by_block"]) == {"ref", "plant", "ctrl", "hybrid"}
    assert set(s["runs"]["nominal/pd+narx-onnx"]["us_per_step_by_block"]) == {"ref", "plant", "ctrl", "narx"}


def test_saved_feedforwards_reload_and_predict_the_recorded_forces(control_summary, robot):
    """The batch models written by the scenario load back (hybrid checked against the robot) and, on the paper's
    test trajectory, predict close to its inverse-dynamics forces (a 2 s excitation: within 5 % RMS)."""
    from cosim.identification.hybrid import HybridModel
    from cosim.identification.narx import NARX
    from symbolic.pgk6 import paper_trajectories

    out, _ = control_summary
    tr = paper_trajectories(robot)[4]
    hyb = HybridModel.load(out / "nominal" / "hybrid.json", robot)
    narx = NARX.load(out / "nominal" / "narx.json")
    for est in (hyb.predict(tr.pose), narx.predict(tr.pose, tr.Qm)):
        assert np.sqrt(np.mean((est - tr.Qm[3:]) ** 2)) < 0.05 * np.sqrt(np.mean(tr.Qm ** 2))


def test_bad_scenario_arguments_raise(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario 'd'"):
        run_scenario("d", tmp_path)
    with pytest.raises(ValueError, match="variants must be a non-empty subset"):
        model_based_control(tmp_path, variants=("windy",), progress=False)
    with pytest.raises(ValueError, match="controllers must be a non-empty subset"):
        model_based_control(tmp_path, controllers=("pd+magic",), progress=False)
    with pytest.raises(ValueError, match="excitation_method must be one of"):
        model_based_control(tmp_path, options=replace(SMALL, excitation_method="chirp"), progress=False)
    with pytest.raises(ValueError, match="trajectories must be indices in 0..5"):
        run_scenario("inverse-dynamics-data", tmp_path, trajectories=[9], progress=False)
    with pytest.raises(ValueError, match=r"t_end must be in \(0, 20.0\] s"):
        run_scenario("inverse-dynamics-data", tmp_path, trajectories=[0], t_end=30.0, progress=False)
    with pytest.raises(ValueError, match=r"trajectory must be a trajectory index in 0..5, got 9"):
        run_scenario("online-identification", tmp_path, trajectory=9, progress=False)
    with pytest.raises(ValueError, match=r"test must be a trajectory index in 0..5, got -1"):
        model_based_control(tmp_path, options=replace(SMALL, test=-1), progress=False)


def test_a_scenario_writes_all_or_nothing(tmp_path):
    out = tmp_path / "a"
    run_scenario("inverse-dynamics-data", out, trajectories=[0, 1], t_end=0.2, progress=False)
    run_scenario("inverse-dynamics-data", out, trajectories=[1], t_end=0.2, progress=False)
    assert not (out / "trajectory_1.csv").exists() and (out / "trajectory_2.csv").is_file()  # nothing stale
    before = (out / "summary.json").read_bytes()
    with pytest.raises(ValueError, match="t_end must be in"):  # fails inside the run, after the folder was opened
        run_scenario("inverse-dynamics-data", out, trajectories=[1], t_end=30.0, progress=False)
    assert (out / "summary.json").read_bytes() == before and (out / "trajectory_2.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]                          # no staging folder left


def test_run_command_parses_and_runs(tmp_path, capsys):
    from cosim.cli import run as run_cmd

    parser = argparse.ArgumentParser(prog="cosim")
    run_cmd.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["run", "inverse-dynamics-data", "--out", str(tmp_path), "--t-end", "0.5",
                              "--no-progress"])
    assert args.func(args) == 0
    assert "Scenario a" in capsys.readouterr().out and (tmp_path / "summary.md").is_file()
    args = parser.parse_args(["run", "inverse-dynamics-data", "--passes", "2"])
    with pytest.raises(ValueError, match="--passes does not apply"):
        args.func(args)
    args = parser.parse_args(["run", "model-based-control", "--scheduler", "sync"])
    with pytest.raises(ValueError, match="--scheduler does not apply to model-based-control: it is an option of "
                                         "robustness"):
        args.func(args)
    args = parser.parse_args(["run", "robustness", "--payloads", "1,heavy"])
    with pytest.raises(ValueError, match="--payloads must be comma-separated numbers, got '1,heavy'"):
        args.func(args)
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "no-such-scenario"])


def test_pam_feedforward_against_pid_alone(tmp_path):
    s = run_scenario("pam-feedforward", tmp_path, duration=20.0, progress=False)
    rms = {k: np.array(v) for k, v in s["tracking_rms_rad"].items()}
    span = np.array(s["reference_span_rad"])
    assert np.all(rms["feedforward"] < 0.3 * span), (rms, span)
    assert np.all(rms["feedforward+pid"] < rms["pid"]), rms          # the inverse model helps the PID
    assert np.all(rms["feedforward+pid"] < rms["feedforward"]), rms  # and feedback helps the inverse model
    assert (tmp_path / "pam_feedforward.png").is_file()
    # the co-simulation (FMU + PID block through the master) agrees with a plain Python loop of the arm
    from _pam_track import track
    from cosim.experiments.pam import PID_GAINS, scenario_d

    sc = scenario_d(duration=20.0)
    plain = track(sc.arm, sc.reference, u_ff=None, gains=PID_GAINS).rms
    np.testing.assert_allclose(rms["pid"], plain, rtol=0.05)


def test_models_identified_on_the_heavier_plant_beat_the_model_with_the_wrong_payload(control_summary):
    _, s = control_summary
    pay = s["rms"]["payload"]
    # position tracking: the identified models have seen the 5 kg payload, the nominal model assumes 2 kg
    for c in ("pd+hybrid", "pd+narx-online"):
        assert pay[c]["position_m"] < 0.2 * pay["pd+ct-nominal"]["position_m"], c
        assert pay[c]["position_m"] < 0.2 * pay["pd"]["position_m"], c
    assert s["targets"]["nominal"]["best"] in ("pd+narx-online", "pd+narx", "pd+narx-onnx", "pd+hybrid")


def test_measured_velocity_as_an_input(tmp_path, robot):
    """With the plant's velocity as a model channel (two lags carry the acceleration) the saved models take 12
    channels and predict the test trajectory's forces (fed the reference velocity) within 5 % RMS."""
    from cosim.identification.hybrid import HybridModel
    from cosim.identification.narx import NARX
    from symbolic.pgk6 import paper_trajectories

    opts = replace(SMALL, models=replace(SMALL.models, velocity_lags=2))
    s = model_based_control(tmp_path, t_end=2.0, options=opts, variants=("nominal",), progress=False,
                            controllers=("pd", "pd+hybrid", "pd+narx-onnx"))
    assert s["layout"]["velocity_lags"] == 2 and s["identification"]["nominal"]["learn_from"] == "measured"
    assert s["rms"]["nominal"]["pd+hybrid"]["position_m"] < s["rms"]["nominal"]["pd"]["position_m"]
    tr = paper_trajectories(robot)[4]
    U = np.hstack([tr.pose, tr.vel])
    narx = NARX.load(tmp_path / "nominal" / "narx.json")
    d = narx.to_dict()
    assert d["input_names"][6:8] == ["X_dot", "Y_dot"] and d["input_lags"] == [4] * 6 + [2] * 6
    hyb = HybridModel.load(tmp_path / "nominal" / "hybrid.json", robot)
    for est in (hyb.predict(U), narx.predict(U, tr.Qm)):
        assert np.sqrt(np.mean((est - tr.Qm[3:]) ** 2)) < 0.05 * np.sqrt(np.mean(tr.Qm ** 2))


def test_noisy_sensors_make_auto_identify_from_the_reference():
    """``learn_from="auto"``: the measured motion with noise-free sensors, the reference with noisy ones, because the
    backward differences amplify the pose noise (the 4-lag acceleration by sqrt(46) / T^2)."""
    from cosim.experiments.pgk6.model_based_control import _layout, learn_source, noise_gain

    assert learn_source(SMALL, noisy=False) == "measured" and learn_source(SMALL, noisy=True) == "reference"
    fixed = replace(SMALL, models=replace(SMALL.models, learn_from="measured"))
    assert learn_source(fixed, noisy=True) == "measured"
    np.testing.assert_allclose(noise_gain(_layout(SMALL))["acceleration_per_s2"], np.sqrt(46) / 0.01 ** 2, rtol=1e-9)
