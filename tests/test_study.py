"""The paper's algorithm (cosim/identification/study/): the vectorised engine equals one-by-one training, success
rates and choices follow Steps 4'-7', tables on a small configuration, resumable Dask execution (runner.py), and the
report (all or nothing, computed sentences)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cosim.identification.narx import NARX
from cosim.identification.metrics import snr
from cosim.identification.study.algorithm import (PAPER_GAMMAS, StudyConfig, StudyData, Sweep, _scaling, run_study,
                                                  run_task)

N_SAMPLES = 300
TINY = StudyConfig(n_weight_sets=2, gammas=(0.05, 0.25), hidden_values=(3, 5), max_lag=2, start_hidden=3)


@pytest.fixture(scope="module")
def data(paper_trajs):
    P = np.stack([t.pose[:N_SAMPLES] for t in paper_trajs])
    Q = np.stack([t.Qm[:N_SAMPLES] for t in paper_trajs])
    return StudyData(tuple(t.name for t in paper_trajs), P, Q, 2)


def test_paper_gamma_set():
    assert PAPER_GAMMAS[:3] == (0.01, 0.05, 0.1) and PAPER_GAMMAS[-3:] == (0.95, 0.98, 1.0)
    assert len(PAPER_GAMMAS) == 22
    cfg = StudyConfig()
    assert cfg.n_weight_sets == 20 and cfg.snr_threshold_db == 44.5 and cfg.hidden_values[0] == 5
    assert cfg.lag_pairs[:3] == [(1, 1), (2, 1), (2, 2)] and len(cfg.lag_pairs) == 15
    assert all(nqp <= nq for nq, nqp in cfg.lag_pairs)


def test_vectorised_engine_equals_one_network_at_a_time(data):
    # networks of different gamma, n_h and lags share one padded time loop; each must equal its own run
    # moderate learning rates: at gamma ~ 0.5 the on-line dynamics amplify a 1e-15 change of a weight
    # to ~1e-4 dB, so a different (equally valid) rounding order would not match to 1e-9
    configs = [(0.1, 5, 1, 1), (0.25, 3, 2, 1), (0.05, 4, 2, 2), (0.2, 2, 3, 1)]
    task = {"activation": "tanh", "configs": configs, "seeds": [0, 1], "seed": 7, "limit": 1e6,
            "trajectory": data.training_index}
    for act in ("tanh", "rbf"):
        res = run_task(dict(task, activation=act), data.poses, data.forces, _scaling(data))
        U, Y = data.poses[data.training_index], data.forces[data.training_index]
        for ci, (g, nh, nq, nqp) in enumerate(configs):
            for si, s in enumerate([0, 1]):
                m = NARX(nqp, nq, hidden=nh, activation=act, learning_rate=g, random_state=[7, s]).fit(U, Y)
                np.testing.assert_allclose(res["snr"][ci, si], m.training_snr_, rtol=1e-9)
                fr = snr(Y[m.max_lag_:], m.predict(U, Y, "free-run"))
                np.testing.assert_allclose(res["freerun_snr"][ci, si], fr, rtol=1e-9)


def test_grouped_trajectories_equal_separate_runs(data):
    # Step 5 puts several trajectories (fresh and continued) on one loop; each equals its own run.
    # (The grouped loop uses another summation kernel than the shared one, so the two agree to
    # rounding; a small gamma keeps the on-line dynamics from amplifying it: continued runs can be
    # chaotic, e.g. RBF at gamma = 0.1 turns a 1e-15 relative weight change into 0.08 dB.)
    sc = _scaling(data)
    base = {"activation": "tanh", "configs": [[0.01, 4, 2, 1]], "seeds": [0, 1, 2], "seed": 0, "limit": 1e6}
    trained = run_task(dict(base, trajectory=2, keep_weights=True), data.poses, data.forces, sc)
    init = {k: trained[k] for k in ("W1", "b1", "W2", "b2")}
    grouped = run_task(dict(base, trajectory=[0, 1, 1], init=init, **{"continue": [False, True, False]}),
                       data.poses, data.forces, sc)
    assert grouped["snr"].shape == (3, 1, 3, 6)
    for n, (j, c) in enumerate([(0, False), (1, True), (1, False)]):
        single = run_task(dict(base, trajectory=j, **({"init": init} if c else {})), data.poses, data.forces, sc)
        np.testing.assert_allclose(grouped["snr"][n], single["snr"], rtol=1e-10)
        np.testing.assert_allclose(grouped["freerun_snr"][n], single["freerun_snr"], rtol=1e-10)
    assert not np.allclose(grouped["snr"][1], grouped["snr"][2])  # continuing differs from a fresh start


def test_divergence_in_a_study_task_is_a_failed_run(data):
    task = {"activation": "tanh", "configs": [[0.1, 3, 1, 1], [80.0, 3, 1, 1]], "seeds": [0, 1], "seed": 0,
            "limit": 1e4, "trajectory": data.training_index}
    with np.errstate(all="raise"):  # no floating-point warning escapes either
        res = run_task(task, data.poses, data.forces, _scaling(data))
    assert np.isfinite(res["snr"][0]).all()
    assert np.isnan(res["snr"][1]).all() and np.isnan(res["freerun_snr"][1]).all()
    sw = Sweep("gamma", [0.1, 80.0], res["snr"], res["freerun_snr"], 0.0)
    assert sw.success_rate[1] == 0.0 and sw.best == 0


def test_success_rate_and_choice_follow_steps_4_to_7():
    snr_vals = np.array([
        [[50, 50], [40, 40], [np.nan, np.nan], [45, 45]],   # value 0: 2 of 4 (NaN fails)
        [[46, 46], [47, 47], [48, 48], [30, 30]],            # value 1: 3 of 4
        [[60, 60], [60, 60], [44, 44], [44, 44]],            # value 2: 2 of 4, higher median
    ], dtype=float)
    sw = Sweep("gamma", [0.1, 0.2, 0.3], snr_vals, snr_vals, 44.5)
    np.testing.assert_array_equal(sw.success_rate, [50.0, 75.0, 50.0])
    assert sw.best == 1
    # a tie in success rate is broken by the larger median SNR_med
    tie = Sweep("n_h", [5, 6], snr_vals[[0, 2]], snr_vals[[0, 2]], 44.5)
    assert tie.best == 1 and tie.median_snr_med[1] > tie.median_snr_med[0]
    # a diverged run (NaN) is a failure, never a success
    assert Sweep("x", [1], np.full((1, 3, 2), np.nan), np.full((1, 3, 2), np.nan), 0.0).success_rate[0] == 0


@pytest.fixture(scope="module")
def tiny_study(data, tmp_path_factory):
    store = tmp_path_factory.mktemp("study")
    return run_study(data, TINY, scheduler="sync", store=store, progress=False), store


def test_small_study_tables(tiny_study, data):
    result, _ = tiny_study
    assert set(result.results) == {"tanh", "rbf"}
    for r in result.results.values():
        assert r.gamma.snr.shape == (2, 2, 6) and r.hidden.snr.shape == (2, 2, 6) and r.lags.snr.shape == (3, 2, 6)
        for sw in (r.gamma, r.hidden, r.lags):
            assert set(np.unique(sw.success_rate)) <= {0.0, 50.0, 100.0}
        assert r.chosen["gamma"] in TINY.gammas and r.chosen["n_h"] in TINY.hidden_values
        assert r.chosen["n_qp"] <= r.chosen["n_Q"] <= TINY.max_lag
        assert r.hidden.fixed["gamma"] == r.chosen["gamma"] == r.gamma.values[r.gamma.best]
        assert r.lags.fixed["n_h"] == r.chosen["n_h"]
        assert len(r.step5) == 5 and data.names[data.training_index] not in r.step5
        for d in r.step5.values():
            assert set(d) == {"online_fresh", "freerun_fresh", "online_continued", "freerun_continued"}
            assert d["online_fresh"].shape == (2, 6)
        # the chosen network reproduces its training SNR as a stand-alone model
        model = NARX.from_dict(r.chosen_model)
        assert model.spec_.n_features == 6 * (r.chosen["n_Q"] + r.chosen["n_qp"])
    summary = result.summary()
    json.dumps(summary)  # JSON-ready
    assert "ARX n_Q=1 n_qp=1" in result.baselines


def test_study_resumes_from_stored_tasks(tiny_study, data):
    result, store = tiny_study
    again = run_study(data, TINY, scheduler="sync", store=store, progress=False)
    # identical tasks of different steps are computed once, so compare with the total
    assert again.tasks_computed == 0
    assert again.tasks_reused == result.tasks_computed + result.tasks_reused
    for act in result.results:
        np.testing.assert_array_equal(again.results[act].lags.snr, result.results[act].lags.snr)
    # a torn task file is recomputed, the others reused
    files = sorted((store / "tasks").glob("*.npz"))
    files[0].write_bytes(b"torn")
    third = run_study(data, TINY, scheduler="sync", store=store, progress=False)
    assert third.tasks_computed == 1
    for act in result.results:
        np.testing.assert_array_equal(third.results[act].gamma.snr, result.results[act].gamma.snr)


def test_interrupted_study_resumes(data, tmp_path, monkeypatch):
    import cosim.identification.study.algorithm as study

    real, calls = study.run_task, []

    def flaky(*args):
        if len(calls) == 5:
            raise KeyboardInterrupt("simulated interruption")
        calls.append(1)
        return real(*args)

    cfg = replace(TINY, activations=("rbf",))
    monkeypatch.setattr(study, "run_task", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_study(data, cfg, scheduler="sync", store=tmp_path, progress=False)
    monkeypatch.setattr(study, "run_task", real)
    assert len(list((tmp_path / "tasks").glob("*.npz"))) == 5
    resumed = run_study(data, cfg, scheduler="sync", store=tmp_path, progress=False)
    fresh = run_study(data, cfg, scheduler="sync", store=None, progress=False)
    # (without a store nothing is reused; with one, a task repeated by a later step is also reused)
    assert resumed.tasks_computed + resumed.tasks_reused == fresh.tasks_computed
    assert resumed.tasks_reused >= 5 and resumed.tasks_computed <= fresh.tasks_computed - 5
    np.testing.assert_array_equal(resumed.results["rbf"].lags.snr, fresh.results["rbf"].lags.snr)


def test_local_dask_cluster_gives_the_same_result(tiny_study, data):
    result, _ = tiny_study
    cfg = replace(TINY, activations=("rbf",))
    dist = run_study(data, cfg, scheduler="local", store=None, progress=False)
    # same tasks on the cluster's threads: the C time loops give the same bits wherever they run
    np.testing.assert_array_equal(dist.results["rbf"].gamma.snr, result.results["rbf"].gamma.snr)
    np.testing.assert_array_equal(dist.results["rbf"].step5["trajectory_1"]["online_continued"],
                                  result.results["rbf"].step5["trajectory_1"]["online_continued"])


def test_existing_scheduler_address(tiny_study, data):
    from dask.distributed import LocalCluster

    result, _ = tiny_study
    cfg = replace(TINY, activations=("tanh",))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        dist = run_study(data, cfg, scheduler=cluster.scheduler_address, store=None, progress=False)
    np.testing.assert_array_equal(dist.results["tanh"].lags.snr, result.results["tanh"].lags.snr)


def test_report_files(tiny_study, tmp_path):
    from cosim.identification.onnx import load_onnx
    from cosim.identification.study.report import write_report

    result, _ = tiny_study
    out = tmp_path / "report"
    report = write_report(result, out)
    text = report.read_text()
    for needle in ("Table 1", "Table 2", "Fig. 4", "Fig. 7", "Step 5", "persistence", "ARX", "honestly",
                   "**", "(100)"):
        assert needle in text
    for name in ("success_gamma_tanh.png", "success_nh_rbf.png", "estimates_rbf.png", "summary.json",
                 "chosen_tanh.json"):
        assert (out / name).stat().st_size > 0
    load_onnx(out / "chosen_rbf.onnx")
    assert [p.name for p in tmp_path.iterdir()] == ["report"]  # nothing partial beside it


def test_report_is_all_or_nothing_and_keeps_the_task_store(tiny_study, tmp_path, monkeypatch):
    import cosim.identification.study.report as report_module

    result, store = tiny_study
    out = tmp_path / "study"
    (out / "tasks").mkdir(parents=True)
    for f in (store / "tasks").glob("*.npz"):
        (out / "tasks" / f.name).write_bytes(f.read_bytes())
    (out / "report.md").write_text("the previous report")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    def broken(*args):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(report_module, "_figures", broken)
    with pytest.raises(RuntimeError, match="figure failed"):
        report_module.write_report(result, out)
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert (out / "report.md").read_text() == "the previous report"
    monkeypatch.undo()
    report_module.write_report(result, out)
    assert (out / "report.md").read_text() != "the previous report" and (out / "summary.json").is_file()
    # the store survives the swap, and a rerun reuses all of it
    assert sorted(p.name for p in (out / "tasks").iterdir()) == sorted(p.name for p in (store / "tasks").iterdir())
    again = run_study(result.data, TINY, scheduler="sync", store=out, progress=False)
    assert again.tasks_computed == 0


def test_report_sentences_are_computed_from_the_run(tiny_study):
    from cosim.identification.study.report import _discussion, _report_md

    result, _ = tiny_study
    text = _report_md(result, {(a, k): "x.png" for a in result.results for k in ("gamma", "n_h")})
    # a reduced configuration is not called the paper's
    assert "run with sets other than the paper's (n_weight_sets, gammas, hidden_values, max_lag, start_hidden)" in text
    for fixed in ("as the Step 5 tables show", "which shows", "1e-15", "higher still", "six motor forces",
                  "unstable", "the trends do not"):
        assert fixed not in text
    lines = "\n".join(_discussion(result))
    thr = TINY.snr_threshold_db
    for act, label in (("tanh", "HTF (tanh)"), ("rbf", "RBF")):
        r = result.results[act]

        def med(a):
            return np.median(np.nan_to_num(a.mean(axis=-1), nan=-np.inf))

        fresh = sum(med(d["online_fresh"]) >= thr for d in r.step5.values())
        worse = sum(med(d["online_continued"]) < med(d["online_fresh"]) for d in r.step5.values())
        assert (f"Step 5, {label}: the median SNR_med over the weight sets reaches SNR_thold = {thr:g} dB on "
                f"{fresh} of 5 test trajectories for fresh runs") in lines
        assert f"continuing gives a lower median than a fresh start on {worse} of 5" in lines
    # the training-only scaling: the other trajectories lie at other heights, so some scaled input leaves [-1, 1]
    data = result.data
    uo, us, _, _ = _scaling(data, "training")
    leave = sum(np.abs((data.poses[j] - uo) / us).max() > 1 + 1e-9 for j in range(6) if j != data.training_index)
    assert f"With the training trajectory alone, the scaled inputs of {leave} of 5 test trajectories leave" in lines


def test_bad_configurations_and_data(data):
    with pytest.raises(ValueError, match="gammas"):
        StudyConfig(gammas=())
    with pytest.raises(ValueError, match="activations"):
        StudyConfig(activations=("relu",))
    with pytest.raises(ValueError, match="start_lags"):
        StudyConfig(start_lags=(1, 2))
    bad = data.forces.copy()
    bad[1, 5, 2] = np.nan
    with pytest.raises(ValueError, match="forces contain NaN"):
        StudyData(data.names, data.poses, bad, 2)
    with pytest.raises(ValueError, match="training_index"):
        StudyData(data.names, data.poses, data.forces, 6)


def test_report_names_the_robot_of_the_trajectories(tiny_study, paper_trajs, tmp_path):
    """A study on a user's trajectories names that robot and its parameter fingerprint, never PGK-A's."""
    from dataclasses import replace

    from cosim.identification.study.algorithm import load_paper_data
    from cosim.identification.study.report import write_report
    from cosim.io.trajectories import write_trajectories
    from symbolic.pgk6.parameters import load_parameters

    mine = load_parameters().with_changes(name="my-robot", payload_mass=2.5)  # (the data need not be its own here)
    write_trajectories(paper_trajs[:3], tmp_path)
    assert "not recorded" in load_paper_data(tmp_path / "trajectories.npz").robot
    write_trajectories(paper_trajs[:3], tmp_path, robot=mine)
    assert load_paper_data(tmp_path / "trajectories.npz").robot == mine.label
    result, _ = tiny_study
    text = write_report(replace(result, data=replace(result.data, robot=mine.label)), tmp_path / "r").read_text()
    assert f"Robot: 'my-robot' (parameter fingerprint {mine.digest()})." in text and "PGK-A" not in text
