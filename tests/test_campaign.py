"""Tests of aprmpc.campaign in one process: campaign files, seeded sampling, the Parquet
dataset, failure rows, reruns and the scoreboard (no dask cluster: see
test_campaign_dask.py for the distributed parts)."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

import aprmpc
from aprmpc import campaign as C
from aprmpc.campaign import dataset, inside_w, sampler, spec, worker
from aprmpc.campaign.scoreboard import render

SMALL = """
[campaign]
name = "unit"
seed = 7
runs_per_arm = 3
duration = 0.3
arms = ["three_link"]
controllers = ["ctc", "pid-fair"]

[scenario]
mass_factor = {dist = "uniform", low = 0.8, high = 1.3}
payload_fraction = {dist = "uniform", low = 0.0, high = 0.2, p = 0.5}
payload_pickup = {dist = "uniform", low = 0.05, high = 0.2}
disturbance_share = {dist = "loguniform", low = 0.001, high = 0.03}
measurement_delay = {dist = "choice", values = [0, 1, 2]}
actuator_lag = {dist = "uniform", low = 0.005, high = 0.03, p = 0.5}
elastic_frequency = {dist = "loguniform", low = 30, high = 150, p = 0.5}

[faults.measurement_burst]
p = 1.0
start = 0.1
duration = 0.05
[faults.torque_loss]
p = 0.5
start = 0.1
duration = 0.1
[faults.reference_jump]
p = 0.5
start = 0.15
"""


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small campaign file, parsed."""
    path = tmp_path_factory.mktemp("campaign") / "small.toml"
    path.write_text(SMALL)
    return C.load_campaign(path)


@pytest.fixture(scope="module")
def done(small, tmp_path_factory):
    """The small campaign run in this process (workers=0), and its rows."""
    out = tmp_path_factory.mktemp("out")
    C.run_campaign(small, out, workers=0, progress=False, print_fn=lambda *a: None)
    return out, dataset.read_table(out / "runs").to_pylist()


# --------------------------------------------------------------------------- files
DEFAULT = aprmpc.model.robot.ROBOTS_DIR.parent / "campaigns" / "default.toml"


def test_default_campaign_file_parses_with_its_arms_and_controllers():
    """campaigns/default.toml is valid: APRMPC, MPC, offset-free MPC, computed torque and the
    fair PID on >= 4 known arms, >= 1000 runs per controller of 8 s, APRMPC with its default
    W (declare_w off)."""
    s = C.load_campaign(DEFAULT)
    assert len(s.arms) >= 4 and set(s.arms) <= set(aprmpc.KNOWN_ROBOTS)
    assert s.runs_per_arm * len(s.arms) >= 1000
    assert s.controllers == ["aprmpc", "mpc", "ofmpc", "ctc", "pid-fair"]
    assert s.duration == 8.0 and s.declare_w is False


def test_the_change_reset_campaign_is_the_default_ones_aprmpc_with_covariance_resetting():
    """campaigns/change_reset.toml plans the default campaign's APRMPC runs (the same
    parameters per arm and index, so the two pair run by run) and builds APRMPC with
    covariance resetting on."""
    s = C.load_campaign(DEFAULT.with_name("change_reset.toml"))
    d = C.load_campaign(DEFAULT)
    assert s.controllers == ["aprmpc"] and (s.arms, s.seed, s.runs_per_arm) == (
        d.arms, d.seed, d.runs_per_arm)
    plan = {(r["arm"], r["index"]): r["params"] for r in C.plan_runs(s, 2).values()}
    base = {(r["arm"], r["index"]): r["params"] for r in C.plan_runs(d, 2).values()
            if r["controller"] == "aprmpc"}
    assert len(plan) == 2 * len(s.arms) and plan == base
    assert s.options["aprmpc"] == {"change_reset": True}
    robot = worker._robot(s.arms[0])
    ref = sampler.build_reference(robot, sampler.sample_params(s, s.arms[0], robot, 0))
    assert aprmpc.make_controller("aprmpc", robot, ref, s.Ts,
                                  **s.options["aprmpc"]).inertial.change_reset


def test_the_auto_noise_campaign_is_the_default_one_with_the_noise_estimated():
    """campaigns/auto_noise.toml plans the default campaign's runs (the same parameters for
    every run id but the options), no controller is told the noise, and every controller
    built from its options estimates it."""
    s = C.load_campaign(DEFAULT.with_name("auto_noise.toml"))
    d = C.load_campaign(DEFAULT)
    assert s.known_noise is False and d.known_noise is True
    assert (s.arms, s.controllers, s.seed, s.runs_per_arm) == (d.arms, d.controllers, d.seed,
                                                               d.runs_per_arm)
    plan, base = C.plan_runs(s, 2), C.plan_runs(d, 2)
    assert ([r["params"] for r in plan.values()] == [r["params"] for r in base.values()])
    robot = worker._robot(s.arms[0])
    ref = sampler.build_reference(robot, sampler.sample_params(s, s.arms[0], robot, 0))
    for name in s.controllers:
        assert s.options[name] == {"sensor_noise_q": "auto", "sensor_noise_v": "auto"}
        ctrl = aprmpc.make_controller(name, robot, ref, s.Ts, **s.options[name])
        assert ctrl.noise_estimator is not None and ctrl.observer is None


def test_aprmpc_starts_on_every_arm_of_the_default_campaign():
    """With the campaign's options, APRMPC's set-up (tube, terminal set) succeeds on every
    arm of campaigns/default.toml for a sampled reference."""
    s = C.load_campaign(DEFAULT)
    for arm in s.arms:
        robot = worker._robot(arm)
        params = sampler.sample_params(s, arm, robot, 0)
        ref = sampler.build_reference(robot, params)
        ctrl = aprmpc.make_controller("aprmpc", robot, ref, s.Ts, **s.options.get("aprmpc", {}))
        assert np.all(ctrl.a_bar > 0), arm


# --------------------------------------------------------------------------- inside W
@pytest.mark.parametrize("options", [{}, {"w_bound": 0.3}, {"w_bound": [0.1, 0.2, 0.4]},
                                     {"w_torque": 1.0}, {"tube": False}])
def test_the_a_bar_of_the_classification_is_the_controllers(three_link, options):
    """inside_w.aprmpc_a_bar gives the a_bar the built APRMPC has, for its default W, an
    acceleration box, a torque box mapped over the reference, and no tube."""
    ref = aprmpc.PaperReference()
    ctrl = aprmpc.make_controller("aprmpc", three_link, ref, 0.01, **options)
    assert np.allclose(inside_w.aprmpc_a_bar(three_link, ref, 0.01, options), ctrl.a_bar,
                       rtol=1e-9, atol=0)


def _params(three_link, scenario: dict, **campaign):
    s = spec.parse_campaign({"campaign": {"arms": ["three_link"], "duration": 1.0,
                                          "controllers": ["ctc"], **campaign},
                             "scenario": scenario})
    p = sampler.sample_params(s, "three_link", three_link, 0)
    return p, sampler.build_reference(three_link, p), sampler.build_plant_config(three_link, p)


def test_acceleration_bound_maps_the_torques_through_the_plants_inverse_inertia(three_link):
    """Without mismatch the bound is max_k |M(q_k)^-1| w over the sampled reference points;
    a heavier plant adds its mismatch; no disturbance and no mismatch give 0."""
    p, ref, cfg = _params(three_link, {"disturbance_share": 0.01})
    w = np.abs(np.asarray(p["disturbance_amplitude"])).sum(axis=1)
    q = ref.sample(np.arange(0.0, 1.0, 0.01)[::5])[0]
    want = np.max([np.abs(np.linalg.inv(three_link.mass_matrix(qk))) @ w for qk in q], axis=0)
    got = inside_w.acceleration_bound(three_link, p, cfg, ref, 1.0, 0.01)
    assert np.allclose(got, want, rtol=1e-9)
    p2, ref2, cfg2 = _params(three_link, {"disturbance_share": 0.01, "mass_factor": 1.2})
    assert np.all(inside_w.acceleration_bound(three_link, p2, cfg2, ref2, 1.0, 0.01) > got)
    p0, ref0, cfg0 = _params(three_link, {})
    assert np.all(inside_w.acceleration_bound(three_link, p0, cfg0, ref0, 1.0, 0.01) == 0)


def test_declare_w_gives_aprmpc_the_runs_bound_and_puts_the_run_inside_w(three_link):
    """Without declare_w a run whose disturbance exceeds APRMPC's default W is outside W
    (w_ratio > 1) for every controller; with declare_w APRMPC runs with that bound as its
    a_bar, the run is inside W (w_ratio = 1) for every controller, and has another id; a
    structural part (noise) keeps it outside W."""
    base = {"campaign": {"arms": ["three_link"], "duration": 0.3, "runs_per_arm": 1,
                         "controllers": ["aprmpc", "ctc"]},
            "scenario": {"disturbance_share": 0.004}}
    plain = spec.parse_campaign(base)
    declared = spec.parse_campaign({**base, "campaign": {**base["campaign"], "declare_w": True}})
    assert declared.spec_hash() != plain.spec_hash()
    rows = {}
    for name, s in (("plain", plain), ("declared", declared)):
        for sp in C.plan_runs(s).values():
            row, rec = worker.execute(sp)
            rows[(name, sp["controller"])] = (row, rec, sp)
    for c in ("aprmpc", "ctc"):
        outside, _, sp0 = rows[("plain", c)]
        inside, _, sp1 = rows[("declared", c)]
        assert outside["status"] == inside["status"] == "complete"
        assert outside["w_ratio"] > 1 and outside["in_w"] is False
        assert inside["w_ratio"] == pytest.approx(1.0) and inside["in_w"] is True
        assert worker.run_id(sp0) != worker.run_id(sp1) and sp1["declare_w"] is True
    row, rec, sp = rows[("declared", "aprmpc")]
    robot = three_link
    params = sp["params"]
    bound = inside_w.acceleration_bound(robot, params, sampler.build_plant_config(robot, params),
                                        sampler.build_reference(robot, params), 0.3, 0.01)
    assert np.allclose(rec.meta["controller_settings"]["a_bar"], bound)
    noisy = spec.parse_campaign({**base, "campaign": {**base["campaign"], "declare_w": True},
                                 "scenario": {**base["scenario"], "noise_q": 1e-5}})
    sp = next(s for s in C.plan_runs(noisy).values() if s["controller"] == "ctc")
    row, _ = worker.execute(sp)
    assert row["w_ratio"] == pytest.approx(1.0) and row["in_w"] is False
    assert row["structural"] == "noise"


def test_declare_w_must_be_a_bool():
    with pytest.raises(ValueError, match="declare_w"):
        spec.parse_campaign({"campaign": {"declare_w": "yes"}})
    with pytest.raises(ValueError, match="known_timing"):
        spec.parse_campaign({"campaign": {"known_timing": 1}})


def test_known_timing_tells_every_controller_its_runs_delay_and_lag(three_link):
    """With known_timing each controller of a run is built with the run's measurement delay
    and its lag times lag_model_factor (the record's settings say so), the runs have other
    ids than the blind campaign's, and a blind run's controller has no compensator."""
    base = {"campaign": {"arms": ["three_link"], "duration": 0.2, "runs_per_arm": 1,
                         "controllers": ["ctc", "mpc"]},
            "scenario": {"measurement_delay": 2, "actuator_lag": 0.02,
                         "lag_model_factor": 1.1}}
    blind = spec.parse_campaign(base)
    told = spec.parse_campaign({**base, "campaign": {**base["campaign"], "known_timing": True}})
    assert told.spec_hash() != blind.spec_hash()
    plans = {name: C.plan_runs(s) for name, s in (("blind", blind), ("told", told))}
    assert not set(plans["blind"]) & set(plans["told"])
    for sp in plans["told"].values():
        row, rec = worker.execute(sp)
        assert row["status"] == "complete", row
        timing = rec.meta["controller_settings"]["timing"]
        assert timing["measurement_delay"] == 2
        assert np.allclose(timing["actuator_lag"], 0.022)
    for sp in plans["blind"].values():
        row, rec = worker.execute(sp)
        assert "timing" not in rec.meta["controller_settings"]


def test_known_noise_tells_every_controller_its_runs_sensor_noise(three_link):
    """With known_noise each controller of a run is built with the run's measurement noise
    (its record's settings say so; an observer filters), the runs have other ids than the
    untold campaign's, and an untold run's controller has no observer."""
    base = {"campaign": {"arms": ["three_link"], "duration": 0.2, "runs_per_arm": 1,
                         "controllers": ["ctc", "aprmpc"]},
            "scenario": {"noise_q": 2e-5, "noise_v": 3e-4}}
    untold = spec.parse_campaign(base)
    told = spec.parse_campaign({**base, "campaign": {**base["campaign"], "known_noise": True}})
    assert told.spec_hash() != untold.spec_hash()
    plans = {name: C.plan_runs(s) for name, s in (("untold", untold), ("told", told))}
    assert not set(plans["untold"]) & set(plans["told"])
    for sp in plans["told"].values():
        row, rec = worker.execute(sp)
        assert row["status"] == "complete", row
        obs = rec.meta["controller_settings"]["observer"]
        assert np.allclose(obs["sensor_noise_q"], 2e-5)
        assert np.allclose(obs["sensor_noise_v"], 3e-4)
    for sp in plans["untold"].values():
        row, rec = worker.execute(sp)
        assert "observer" not in rec.meta["controller_settings"]
    with pytest.raises(ValueError, match="known_noise"):
        spec.parse_campaign({"campaign": {"known_noise": "yes"}})


@pytest.mark.parametrize("text, words", [
    ("[campaign]\ncontrollers = ['nope']", "unknown controller"),
    ("[scenario]\nmass = 1.0", "unknown dimension 'mass'"),
    ("[scenario]\nmass_factor = {dist = 'gauss'}", "unknown dist"),
    ("[scenario]\nmass_factor = {dist = 'uniform', low = 2, high = 1}", "low must be <= high"),
    ("[scenario]\nmass_factor = {dist = 'uniform', low = 1}", "missing ['high']"),
    ("[faults.meteor]\np = 1", "unknown fault 'meteor'"),
    ("[faults.torque_loss]\np = 2", "p must be in"),
    ("[campaign]\nrun = 3", "unknown key"),
    ("[campaign\n", "not valid TOML"),
])
def test_bad_campaign_files_say_what_is_wrong(tmp_path, text, words):
    """Each mistake in a campaign file raises ValueError naming it."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        C.load_campaign(path)
    assert words in str(info.value)


def test_spec_hash_ignores_the_run_count(small):
    """Asking for more runs keeps the hash (the campaign extends), any other change not."""
    import dataclasses

    assert dataclasses.replace(small, runs_per_arm=99).spec_hash() == small.spec_hash()
    assert dataclasses.replace(small, seed=8).spec_hash() != small.spec_hash()


# --------------------------------------------------------------------------- sampling
def test_sampling_is_reproducible_and_independent_per_dimension(small, three_link):
    """The same (seed, arm, index) gives the same params; another index other params; a
    dimension added to the file leaves the others' draws unchanged."""
    a = sampler.sample_params(small, "three_link", three_link, 1)
    assert sampler.sample_params(small, "three_link", three_link, 1) == a
    assert sampler.sample_params(small, "three_link", three_link, 2) != a
    import dataclasses

    more = dataclasses.replace(small, scenario={**small.scenario, "noise_q": spec.Dist.parse(
        {"dist": "uniform", "low": 1e-4, "high": 2e-4}, "x")})
    b = sampler.sample_params(more, "three_link", three_link, 1)
    assert b["noise_q"] > 0
    assert {k: v for k, v in b.items() if k != "noise_q"} == {
        k: v for k, v in a.items() if k != "noise_q"}


@pytest.mark.parametrize("arm", ["three_link", "ur10", "xarm7"])
def test_torque_shares_mean_the_same_acceleration_on_every_arm(arm):
    """The default campaign's torques are sized by each joint's inertia (sampler docstring):
    its largest disturbance and random torque accelerate no joint of any arm by more than
    their shares of A_s = 100 rad/s² (shares of the torque limit alone gave the xArm7's wrist
    thousands of rad/s²), and no torque exceeds the joint's limit."""
    camp = C.load_campaign(DEFAULT)
    robot = aprmpc.load_robot(arm)
    J = sampler.effective_inertia(robot)
    ts = sampler.torque_scale(robot)
    assert np.all(ts <= robot.tau_max) and np.all(ts > 0)
    share_max = (camp.scenario["disturbance_share"].high
                 + camp.scenario["torque_noise_share"].high)
    worst = 0.0
    for i in range(40):
        p = sampler.sample_params(camp, arm, robot, i)
        w = np.abs(np.asarray(p["disturbance_amplitude"])).sum(axis=1) + np.asarray(
            p["torque_noise"])
        worst = max(worst, float(np.max(w / J)))
    assert worst <= share_max * sampler.TORQUE_ACCELERATION * (1 + 1e-9)


def test_distributions_respect_their_bounds_and_p():
    """uniform stays in [low, high], p = 0 gives the off value, choice only its values."""
    rng = np.random.default_rng(0)
    u = spec.Dist.parse({"dist": "uniform", "low": 2.0, "high": 3.0}, "u")
    assert all(2.0 <= x <= 3.0 for x in u.sample(rng, 200))
    off = spec.Dist.parse({"dist": "uniform", "low": 2.0, "high": 3.0, "p": 0.0}, "u")
    assert off.sample(rng, off="OFF") == "OFF"
    ch = spec.Dist.parse({"dist": "choice", "values": [1, 2], "weights": [0, 1]}, "c")
    assert set(ch.sample(rng, 50)) == {2}


def test_plan_pairs_every_controller_with_the_same_scenario(small):
    """Each scenario index is run by every controller with identical params."""
    plan = C.plan_runs(small)
    assert len(plan) == 3 * 2
    by_index = {}
    for s in plan.values():
        by_index.setdefault(s["index"], []).append(s)
    for runs in by_index.values():
        assert {r["controller"] for r in runs} == {"ctc", "pid-fair"}
        assert runs[0]["params"] == runs[1]["params"]


# --------------------------------------------------------------------------- dataset
def test_dataset_read_back_equals_what_was_computed(tmp_path, small):
    """Rows written by write_batch and read back are equal, field by field (NaN and None
    included), and the part file is a plain Parquet file."""
    rows = [worker.run_one(s) for s in list(C.plan_runs(small).values())[:3]]
    rows[0]["rmse_tail"] = float("nan")
    path = dataset.write_batch(tmp_path, rows)
    back = dataset.read_table(tmp_path).to_pylist()
    assert len(back) == len(rows)
    for got, want in zip(back, rows, strict=True):
        for key in dataset.RUN_SCHEMA.names:
            a, b = got[key], want.get(key)
            if isinstance(b, float) and math.isnan(b):
                assert math.isnan(a)
            else:
                assert a == b, key
    assert pq.read_table(path).num_rows == 3
    assert not list(tmp_path.glob(".*.tmp"))


def test_dataset_keeps_the_first_row_of_a_duplicated_id(tmp_path):
    """Two parts holding the same run id read back as one row (the first)."""
    dataset.write_batch(tmp_path, [{"run_id": "a", "status": "complete"}])
    dataset.write_batch(tmp_path, [{"run_id": "a", "status": "exception"},
                                   {"run_id": "b", "status": "complete"}])
    rows = dataset.read_table(tmp_path).to_pylist()
    assert [(r["run_id"], r["status"]) for r in rows] == [("a", "complete"), ("b", "complete")]
    assert dataset.finished_ids(tmp_path) == {"a", "b"}


def test_stale_temporary_files_are_ignored_and_cleaned(tmp_path):
    """A half-written batch (its .tmp file) is never read and is removed by the engine."""
    dataset.write_batch(tmp_path, [{"run_id": "a"}])
    (tmp_path / ".part-x.parquet.tmp").write_bytes(b"PAR1 garbage")
    assert dataset.finished_ids(tmp_path) == {"a"}
    assert dataset.clean_stale(tmp_path) == 1


# --------------------------------------------------------------------------- runs
def test_campaign_rows_are_complete_and_carry_their_parameters(done, small):
    """Every planned run has one row with its status, metrics and the spec it ran."""
    _, rows = done
    plan = C.plan_runs(small)
    assert sorted(r["run_id"] for r in rows) == sorted(plan)
    for r in rows:
        assert r["status"] in ("complete", "diverged", "exception", "setup_error", "timeout")
        s = json.loads(r["spec_json"])
        assert worker.run_id(s) == r["run_id"]
        assert s["params"] == plan[r["run_id"]]["params"]
        assert "measurement_burst" in r["faults"]
        if r["status"] == "complete":
            assert r["samples"] == 30 and r["rejected_measurements"] >= 1
            assert r["nonfinite_torques"] == 0


def test_resume_skips_every_finished_run(done, small):
    """Running the finished campaign again runs nothing and adds no row."""
    out, rows = done
    n_parts = len(dataset.parts(out / "runs"))
    summary = C.run_campaign(small, out, workers=0, progress=False, print_fn=lambda *a: None)
    assert summary["done"] == 0 and summary["skipped"] == len(rows)
    assert len(dataset.parts(out / "runs")) == n_parts


def test_a_run_that_raises_is_a_row_with_its_status(tmp_path, small):
    """A controller that refuses its options gives a setup_error row with the exception
    text; a crash inside fn is an exception row (map_runs' guard)."""
    import dataclasses

    bad = dataclasses.replace(small, options={"pid-fair": {"bandwidth": -1.0}})
    C.run_campaign(bad, tmp_path, workers=0, progress=False, scoreboard=False,
                   print_fn=lambda *a: None)
    rows = dataset.read_table(tmp_path / "runs").to_pylist()
    refused = [r for r in rows if r["controller"] == "pid-fair"]
    assert refused and all(r["status"] == "setup_error" for r in refused)
    assert all("bandwidth must be > 0" in r["exception"] for r in refused)
    res = C.map_runs(_boom, {"x": 1}, workers=0, out=tmp_path / "boom", progress=False,
                     schema=None)
    assert res["x"]["status"] == "exception" and "ZeroDivisionError" in res["x"]["exception"]
    assert dataset.read_table(tmp_path / "boom").to_pylist()[0]["status"] == "exception"


def test_a_run_over_its_wall_budget_is_a_timeout_row(small):
    """A budget of 0 s stops the loop at its first step: status timeout, partial metrics."""
    s = next(iter(C.plan_runs(small).values()))
    row = worker.run_one({**s, "max_wall_s": 1e-9})
    assert row["status"] == "timeout" and "budget" in row["exception"]


def test_a_run_whose_error_stays_above_lost_error_is_stopped_as_lost(three_link):
    """lost_error / lost_after: plain MPC blind to a 2-sample delay loses the paper's arm
    (its error passes 0.05 rad and stays there): stopped as "lost" after lost_after, with
    the samples run kept; computed torque on the same plant completes under the same rule;
    lost_error = 0 (the default) never stops a run; bad values name the key."""
    base = {"campaign": {"arms": ["three_link"], "duration": 4.0, "runs_per_arm": 1,
                         "controllers": ["mpc", "ctc"], "lost_error": 0.05,
                         "lost_after": 0.5},
            "scenario": {"measurement_delay": 2}}
    s = spec.parse_campaign(base)
    rows = {sp["controller"]: worker.run_one(sp) for sp in C.plan_runs(s).values()}
    lost, ok = rows["mpc"], rows["ctc"]
    assert lost["status"] == "lost" and "0.05 rad for 0.5 s" in lost["exception"]
    assert 50 < lost["samples"] < 400 and lost["failed_at"] >= 0.5
    assert ok["status"] == "complete" and ok["samples"] == 400
    plain = spec.parse_campaign({**base, "campaign": {k: v for k, v in base["campaign"].items()
                                                      if not k.startswith("lost")}})
    assert plain.lost_error == 0
    assert {sp["controller"]: sp for sp in C.plan_runs(plain).values()}["mpc"].get(
        "lost_error") is None
    # the rule is a budget: the runs keep the ids and the hash of a campaign without it
    assert set(C.plan_runs(plain)) == set(C.plan_runs(s))
    assert plain.spec_hash() == s.spec_hash()
    for bad in (-1, "x", float("nan"), True):
        with pytest.raises(ValueError, match="lost_error"):
            spec.parse_campaign({"campaign": {"lost_error": bad}})


def _boom(spec):
    return {"value": 1 / 0}


def test_rerun_reproduces_the_stored_row_and_writes_a_record(done, tmp_path):
    """--rerun's library call gives the same metrics as the row and a loadable record."""
    out, rows = done
    row = next(r for r in rows if r["status"] == "complete")
    stored, fresh, path = C.rerun(out, row["run_id"], tmp_path)
    for key in ("rmse_tail", "iafv", "input_limit_hits", "fallbacks", "rejected_measurements"):
        assert fresh[key] == stored[key]
    rec = aprmpc.load_record(path)
    assert rec.meta["campaign_run"] == row["run_id"]


def test_cli_rerun_and_usage_errors(done, tmp_path, capsys):
    """The CLI reruns a run (exit 0, says it reproduces), and exits 2 on usage errors."""
    from aprmpc.cli.campaign import main

    out, rows = done
    assert main(["--rerun", str(out), rows[0]["run_id"], "--record", str(tmp_path)]) == 0
    assert "reproduces its row" in capsys.readouterr().out
    assert main(["--rerun", str(out), "nope"]) == 2
    assert main(["--config", "x.toml"]) == 2
    assert main(["--config", "missing.toml", "--out", str(tmp_path)]) == 2
    assert main(["--runs", "3"]) == 2


def test_cli_seed_draws_other_scenarios_from_the_same_file(small, done, tmp_path):
    """``--seed`` replaces the file's campaign seed (a held-out check): the campaign is
    stored with it, its runs are other runs (no id shared), and a rerun of one reproduces
    it from its row."""
    import json

    from aprmpc.cli.campaign import main

    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    out = tmp_path / "heldout"
    assert main(["--config", str(cfg), "--out", str(out), "--seed", str(small.seed + 1),
                 "--runs", "1", "--workers", "0", "--quiet"]) == 0
    assert json.loads((out / "campaign.json").read_text())["spec"]["seed"] == small.seed + 1
    rows = dataset.read_table(out / "runs").to_pylist()
    assert rows and not {r["run_id"] for r in rows} & {r["run_id"] for r in done[1]}
    assert main(["--rerun", str(out), rows[0]["run_id"]]) == 0


def test_scoreboard_lists_every_controller_and_a_rerun_command(done):
    """The scoreboard has a row per controller, the worst runs' rerun commands, the
    targets section and figures that exist."""
    out, _ = done
    text = render(out)
    for c in ("ctc", "pid-fair"):
        assert f"| {c} |" in text
    assert f"--rerun {out} " in text
    assert "## APRMPC's targets" in text
    assert (out / "scoreboard.md").is_file()
    assert (out / "figures" / "tail_rmse_ecdf.png").stat().st_size > 1000


def test_scoreboard_of_a_partial_campaign_says_so(small, tmp_path):
    """A dataset with fewer scenarios than the file plans is called a partial campaign."""
    C.run_campaign(small, tmp_path, runs_per_arm=1, workers=0, progress=False,
                   print_fn=lambda *a: None)
    assert "A partial campaign**: 1 of the 3 scenarios" in render(tmp_path)


def test_part_table_counts_lost_runs_per_plant_part():
    """A run is lost when it did not complete or its tail RMSE exceeds LOST_RMSE; each part
    counts the runs that have it, the last column the runs with no part and no fault."""
    from aprmpc.campaign.scoreboard import LOST_RMSE, part_table

    rows = [
        {"controller": "a", "status": "complete", "rmse_tail": 1e-4, "structural": ""},
        {"controller": "a", "status": "complete", "rmse_tail": 10 * LOST_RMSE,
         "structural": ""},
        {"controller": "a", "status": "timeout", "rmse_tail": None, "structural": "delay,lag"},
        {"controller": "a", "status": "complete", "rmse_tail": 1e-3, "structural": "lag"},
        {"controller": "a", "status": "complete", "rmse_tail": float("nan"),
         "structural": "elastic"},
    ]
    line = next(r for r in part_table(rows, ["a"]).splitlines() if r.startswith("| a |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells == ["a", "1 / 1", "1 / 2", "1 / 1", "0 / 0", "1 / 2"]


def test_paired_table_compares_the_same_scenarios():
    """Wins count per scenario index (a failure is ∞, equal tails count half), the median
    ratio only over scenarios both completed; scenarios only one controller ran are left
    out."""
    from aprmpc.campaign.scoreboard import paired, paired_table

    def row(c, i, tail, status="complete"):
        return {"controller": c, "arm": "x", "index": i, "status": status, "rmse_tail": tail}

    rows = [row("a", 0, 1.0), row("b", 0, 2.0),          # a lower, ratio 0.5
            row("a", 1, 3.0), row("b", 1, 1.0),          # b lower, ratio 3
            row("a", 2, 1.0), row("b", 2, None, "lost"),  # a lower (b is ∞), no ratio
            row("a", 3, None, "lost"), row("b", 3, None, "lost"),  # tie
            row("a", 4, 1.0), row("b", 4, 1.0),          # tie, ratio 1
            row("a", 5, 9.0)]                            # b never ran it
    wins, ratio, n = paired(rows, "x", "a", "b")
    assert n == 5 and wins == pytest.approx((1 + 0 + 1 + 0.5 + 0.5) / 5)
    assert ratio == pytest.approx(1.0)  # median of 0.5, 3, 1
    line = paired_table(rows, ["a", "b"], ["x"], name="a").splitlines()[-1]
    assert line == "| x | 60 % · 1 |"


def test_guard_table_counts_the_trips_and_the_elastic_runs():
    """One line per controller whose guard tripped somewhere: trips / runs, trips on
    elastic runs, the controller's elastic runs, the median trip time; none: one sentence."""
    from aprmpc.campaign.scoreboard import guard_table

    def row(c, off, structural=""):
        return {"controller": c, "bias_off_at": off, "structural": structural}

    rows = [row("a", 1.2, "elastic"), row("a", 1.5, "delay,elastic"), row("a", 3.0, "delay"),
            row("a", None, "elastic"), row("a", None), row("b", None, "elastic")]
    lines = guard_table(rows, ["a", "b"]).splitlines()
    assert lines[2:] == ["| a | 3 / 5 | 2 | 3 | 1.50 |"]
    assert guard_table([row("b", None)], ["b"]) == "The guard tripped in no run."
