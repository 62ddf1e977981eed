"""The model stage, its CLI and report section on hand-made tables generated from known constants."""

import json
import re
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.muscle import cycling as C, params as P, quadriceps as Q
from pipeline.models import stage as S
from pipeline.models.commands import model
from pipeline.models.compare import CYCLING_REVOLUTIONS
from pipeline.render import Report, Tables
from pipeline.runner import Context
from pipeline.study import require_study
from pipeline.tables import write_table

ANGLES = np.array([15, 30, 45, 60, 75, 90.0])
VELOCITIES = np.array([30, 60, 120, 240.0])
# the constants the synthetic measurements are generated with, and the fit must recover
TRUTH = replace(P.default_quadriceps().with_slack_lengths(0.150, 0.362).with_strength(520.0),
                hill=replace(P.HillParams(), a_rel=0.42, b_rel_per_s=2.0))


def biodex_tables(subject="S01", truth=TRUTH):
    ta = pd.DataFrame({"subject": subject, "angle_deg": ANGLES,
                       "net_torque_nm": Q.isometric_torque_nm(truth, ANGLES), "n_contractions": 3})
    ta["max_torque_nm"] = ta["net_torque_nm"].max()
    ta["net_torque_normalised"] = ta["net_torque_nm"] / ta["max_torque_nm"]
    iso60 = float(Q.isometric_torque_nm(truth, 60.0))
    kin = pd.DataFrame({"subject": subject, "velocity_dps": np.r_[0.0, VELOCITIES],
                        "net_torque_nm": np.r_[iso60, Q.isokinetic_torque(truth, VELOCITIES)]})
    kin["active_torque_nm"] = kin["net_torque_nm"] + 2.0      # not used by the model
    return ta, kin


def cycling_profile(study, trial_id, quad, stim=(300.0, 20.0)):
    row = study.trials.set_index("trial_id").loc[trial_id]
    geom = C.geometry_from_subjects(study.subjects, row["subject"], row.to_dict())
    prm = replace(P.default_cycling(), n_revolutions=CYCLING_REVOLUTIONS)
    prm = replace(prm, muscles=replace(prm.muscles, quadriceps=quad))
    prof = C.crank_torque_profile(geom, {"quadriceps": stim}, prm)
    return pd.DataFrame({"trial_id": trial_id, "subject": row["subject"], "session": row["session"],
                         "trial": row["trial"], "angle_deg": prof["crank_angle_deg"],
                         "net_torque_nm": prof["crank_torque_nm"], "muscle": "quadriceps",
                         "onset_deg": stim[0], "offset_deg": stim[1]})


@pytest.fixture(scope="module")
def staged(tmp_path_factory):
    from tests.conftest import write_tiny_study

    study = require_study(write_tiny_study(tmp_path_factory.mktemp("m") / "tiny"))
    cyc_id = study.trials.loc[study.trials["session"].str.startswith("cycling"), "trial_id"].iloc[0]
    ta, kin = biodex_tables()
    prof = cycling_profile(study, cyc_id, TRUTH)
    ctx = Context(study=study, tables={"biodex_torque_angle": ta, "biodex_isokinetic": kin,
                                       "cycling_profiles": prof})
    return study, ctx, S.run(ctx)


def test_stage_recovers_the_simulating_constants(staged):
    _, _, out = staged
    par = out["model_parameters"]
    fit = par[(par["subject"] == "S01") & (par["variant"] == "fitted")].set_index("parameter")["value"]
    assert fit["vastus_slack_m"] == pytest.approx(0.150, abs=2e-4)
    assert fit["rectus_slack_m"] == pytest.approx(0.362, abs=1e-3)
    assert fit["strength_n"] == pytest.approx(520.0, rel=5e-3)
    assert fit["a_rel"] == pytest.approx(0.42, rel=3e-2)
    assert fit["b_rel_per_s"] == pytest.approx(2.0, rel=3e-2)
    lit = par[(par["subject"] == "S01") & (par["variant"] == "literature")].set_index("parameter")["value"]
    assert lit["vastus_slack_m"] == 0.156 and lit["a_rel"] == 0.35        # seed 000 Table 1 / App. A
    summ = out["model_fit_summary"]
    summ = summ[summ["subject"] == "S01"].set_index("curve")          # "all": the test over subjects
    assert summ.loc["torque_angle", "rms_fitted_percent"] < 0.1
    assert summ.loc["torque_velocity", "rms_fitted_percent"] < 0.2
    assert summ.loc["torque_angle", "rms_literature_percent"] > 1.0       # literature ≠ truth
    pred = out["model_predictions"]
    ta = pred[pred["curve"] == "torque_angle"]
    assert np.allclose(ta["fitted_torque_nm"], ta["measured_torque_nm"], rtol=5e-3)
    assert ta["measured_normalised"].max() == pytest.approx(1.0)
    tv = pred[pred["curve"] == "torque_velocity"]
    assert list(tv["velocity_dps"]) == list(VELOCITIES) and (tv["angle_deg"] == 60).all()


def test_stage_crank_torque_agreement(staged):
    _, _, out = staged
    ag = out["model_cycling_agreement"].set_index("variant")
    # the fitted quadriceps is the simulating one: the profiles coincide
    assert ag.loc["fitted", "pearson_r"] > 0.999
    assert ag.loc["fitted", "rms_nm"] < 0.02 * out["model_cycling_profiles"]["measured_torque_nm"].abs().max()
    assert ag.loc["literature", "rms_nm"] > ag.loc["fitted", "rms_nm"]
    assert ag.loc["fitted", "n_bins"] == 180
    prof = out["model_cycling_profiles"]
    assert len(prof) == 180 and np.allclose(prof["angle_deg"], np.arange(0, 360, 2.0))
    qa = out["qa"]
    assert set(qa["stage"]) == {"model"} and (qa["status"] == "pass").all()


def test_stage_tables_declared_and_interaction_present(staged):
    _, _, out = staged
    assert set(out) - {"qa"} == set(S.PROVIDES)
    steps = out["model_interaction"]
    assert list(steps["step"]) == ["delp", "delp_hill", "sarcomere", "sarcomere_arm",
                                   "sarcomere_arm_pm", "sarcomere_arm_hill"]
    curves = out["model_curves"]
    fl = curves[(curves["curve"] == "force_length") & (curves["variant"] == "delp")]
    assert fl["y"].max() == pytest.approx(1.0, abs=1e-2) and fl["y"].min() == 0.0
    arm = curves[(curves["curve"] == "moment_arm") & (curves["variant"] == "literature")]
    assert arm.set_index("x").loc[0.0, "y"] == pytest.approx(0.0347)      # 000 Eq. 2 at full extension


def test_stage_without_inputs_is_empty_and_warns(staged):
    study, _, _ = staged
    out = S.run(Context(study=study, tables={}))
    assert out["model_predictions"].empty and out["model_cycling_agreement"].empty
    warned = set(out["qa"].loc[out["qa"]["status"] == "warn", "check"])
    assert {"input_biodex_torque_angle", "input_biodex_isokinetic", "input_cycling_profiles"} <= warned


def test_report_section_reads_only_the_written_tables(staged, tmp_path):
    from pipeline.models.report import model_section

    _, _, out = staged
    assert model_section(Report(Tables(tmp_path))) is None
    for name, frame in out.items():
        if name != "qa":
            write_table(tmp_path, name, frame)
    report = Report(Tables(tmp_path))
    html = model_section(report)
    assert html.startswith("<h2>Muscle model</h2>") and html.count("<img") == 5   # Figs. 3, 5, 4+6, 7+8, crank torque
    assert [f.name for f in report.figures] == ["model-torque-angle", "model-torque-velocity",
                                                "moment-arm-force-length",
                                                "parameter-interaction", "crank-torque"]
    # each figure under its own heading: between two figures there is an <h3>
    pieces = html.split("<figure")
    assert all("<h3>" in piece for piece in pieces[:-1])
    # one subject (S01), one fitted variant: every caption gives n
    assert "n = 1 subject, 6 angles" in report.figures[0].caption
    assert "n = 1 subject, 4 velocities" in report.figures[1].caption


def test_key_results_link_to_headings_of_the_section(staged, tmp_path):
    from pipeline.models.report import key_results, model_section
    from pipeline.render import slug

    _, _, out = staged
    for name, frame in out.items():
        if name != "qa":
            write_table(tmp_path, name, frame)
    report = Report(Tables(tmp_path))
    html = model_section(report)
    results = key_results(report)
    assert {k.heading for k in results} <= {h for h in re.findall(r"<h3>([^<]+)</h3>", html)}
    assert all(slug(k.heading) for k in results)
    crank = next(k for k in results if k.analysis == "Muscle model vs crank torque")
    # one quadriceps trial simulated with the fitted (= simulating) constants: r = 1.00
    assert "quadriceps, fitted constants: r = 1.00" in crank.finding
    assert "1 trial, 1 subject" in crank.finding
    ta = next(k for k in results if k.analysis == "Muscle-model torque–angle fit")
    # the fitted curve is the simulating one: RMS error 0.0 % to one decimal
    assert "fitted 0.0 % (n = 1 subject)" in ta.finding


# --------------------------------------------------------------------------------- CLI

def test_cli_predict_json_and_params_file(tmp_path):
    r = CliRunner().invoke(model, ["predict", "--angles", "30,60", "--velocities", "0,60,240", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    vel = {x["velocity_dps"]: x for x in d["isokinetic_60deg"]}
    assert vel[0.0]["torque_relative_to_isometric_60"] == pytest.approx(1.0)
    assert vel[0.0]["torque_nm"] == pytest.approx(d["isometric_60deg_nm"])
    assert 0 < vel[240.0]["torque_relative_to_isometric_60"] < vel[60.0]["torque_relative_to_isometric_60"] < 1
    (tmp_path / "p.json").write_text(json.dumps({"hill": {"b_rel_per_s": 1e6}}))
    fast = json.loads(CliRunner().invoke(model, ["predict", "--velocities", "240", "--json",
                                                 "--params", str(tmp_path / "p.json")]).output)
    # b → ∞: Hill's curve is flat, no loss of force with velocity (000 Eq. 6 limit)
    assert fast["isokinetic_60deg"][0]["torque_relative_to_isometric_60"] == pytest.approx(1.0, abs=1e-3)
    (tmp_path / "bad.json").write_text(json.dumps({"hil": {}}))
    bad = CliRunner().invoke(model, ["predict", "--params", str(tmp_path / "bad.json")])
    assert bad.exit_code != 0 and "hil" in bad.output


def test_cli_cycling_quadriceps_propels():
    r = CliRunner().invoke(model, ["cycling", "--onset", "300", "--offset", "20", "--muscle", "quadriceps", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert len(d["profile"]) == 180 and d["mean_torque_nm"] > 0


def test_cli_study_commands(staged, tmp_path):
    study, _, out = staged
    runner = CliRunner()
    missing = runner.invoke(model, ["fit", str(study.root), "--processed", str(tmp_path)])
    assert missing.exit_code != 0 and "nmes run" in missing.output
    folder = tmp_path / study.name
    ta, kin = biodex_tables()
    write_table(folder, "biodex_torque_angle", ta)
    write_table(folder, "biodex_isokinetic", kin)
    r = runner.invoke(model, ["fit", str(study.root), "--processed", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    par = {(x["subject"], x["parameter"]): x["value"] for x in json.loads(r.output)["parameters"]}
    assert par[("S01", "vastus_slack_m")] == pytest.approx(0.150, abs=2e-4)
    r = runner.invoke(model, ["compare", str(study.root), "--processed", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert (folder / "model_fit_summary.parquet").is_file()
    assert pd.read_parquet(folder / "model_cycling_agreement.parquet").empty   # no cycling table
    assert not (folder / "model").exists()                      # one copy of the model tables
    qa = pd.read_parquet(folder / "qa.parquet")
    assert (qa["stage"] == "model").any()
