"""Agreement of modelled and measured crank torque (seed 003 §4.4.4; seed 000 §3).

003 §4.4.4: "Tables were produced giving the predicted and average measured crank torques for
every even crank angle between 0 and 360 deg. Pearson's product moment correlation was calculated
to indicate the similarity between measured and predicted crank torques." Per trial and model
variant: Pearson r (:func:`scipy.stats.pearsonr`) and the RMS difference over the even crank
angles 0–358° both profiles have.

000 §3: "paired t-tests were performed using the squared differences between all measured and
modelled … torque values" to decide whether a model change improved the fit. The paper's test
treats every (trial, angle) point as an independent observation; neighbouring 2° bins of one
trial and the trials of one subject are not (on the bundled example it gave df 5,759 and
p = 1e-19). Here, for every pair of model variants, per muscle and over all muscles, the test is
over subjects (``unit = "subject"``): each subject's mean squared difference over all its trials
and bins under each variant, compared by a paired t-test (:func:`pingouin.ttest`) with
n_subjects − 1 degrees of freedom; fewer than 3 subjects, or differences at floating-point noise,
is "not estimable" (:mod:`.inference`). Per trial and per bin the comparison is descriptive only:
Pearson r and the RMS difference, with no p.

The modelled profiles come from the muscle-model stage: ``model_cycling_profiles`` with the
measured profile in ``measured_torque_nm`` and one ``<variant>_torque_nm`` column per variant
(wide), or a long table with ``variant`` and ``model_torque_nm``. Without such a table the
analysis is skipped with the reason reported.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..inference import MIN_RESIDUAL_DF, MODEL_RTOL, SUBJECT, spread_is_noise, t_report
from .ttest import paired_ttest

__all__ = ["AGREEMENT_COLUMNS", "KEYS", "PROFILE_TABLES", "TEST_COLUMNS", "agreement",
           "modelled_profiles", "representative_levels", "variant_tests"]

PROFILE_TABLES = ("model_cycling_profiles",)
KEYS = ["trial_id", "subject", "session", "trial", "muscle", "onset_deg", "offset_deg"]
AGREEMENT_COLUMNS = [*KEYS, "variant", "n_bins", "pearson_r", "rms_nm", "mean_sq_diff_nm2",
                     "status"]
TEST_COLUMNS = ["muscle", "unit", "n_units", "n_trials", "variant_a", "variant_b", "mean_sq_a",
                "mean_sq_b", "mean_difference", "t", "df", "p", "cohen_d", "significant",
                "better", "status", "reason", "report"]


def modelled_profiles(tables) -> tuple[pd.DataFrame | None, str]:
    """The modelled profiles in long form (``variant``, ``model_torque_nm``,
    ``measured_torque_nm``), or ``None`` and why not."""
    frame, name = None, ""
    for candidate in PROFILE_TABLES:
        t = tables.get(candidate)
        if t is not None and len(t):
            frame, name = t, candidate
            break
    if frame is None:
        return None, ("no modelled crank-torque profiles (" + " / ".join(PROFILE_TABLES) +
                      "): the muscle-model stage did not run or wrote none")
    f = frame.copy()
    if "variant" in f.columns:
        model_col = next((c for c in ("model_torque_nm", "modelled_torque_nm", "torque_nm")
                          if c in f.columns), None)
        if model_col is None:
            return None, f"{name} has a variant column but no model_torque_nm"
        long = f.rename(columns={model_col: "model_torque_nm"})
    else:
        variants = [c[:-len("_torque_nm")] for c in f.columns
                    if c.endswith("_torque_nm") and c not in ("measured_torque_nm", "net_torque_nm")]
        if not variants:
            return None, f"{name} has no <variant>_torque_nm column"
        keep = [c for c in f.columns if not (c.endswith("_torque_nm") and
                                             c[:-len("_torque_nm")] in variants)]
        long = pd.concat([f[keep].assign(variant=v, model_torque_nm=f[f"{v}_torque_nm"])
                          for v in variants], ignore_index=True)
    if "measured_torque_nm" not in long.columns:
        prof = tables.get("cycling_profiles")
        if prof is None or "net_torque_nm" not in prof.columns:
            return None, f"{name} has no measured_torque_nm and cycling_profiles is missing"
        long = long.merge(prof[["trial_id", "angle_deg", "net_torque_nm"]]
                          .rename(columns={"net_torque_nm": "measured_torque_nm"}),
                          on=["trial_id", "angle_deg"], how="left")
    for k in KEYS:
        if k not in long.columns:
            long[k] = np.nan if k in ("onset_deg", "offset_deg", "trial") else ""
    # a variant the model stage did not compute for a trial (a subject whose fit failed has no
    # "fitted" profile) is absent from every comparison, not a row of empty values
    long = long[pd.to_numeric(long["model_torque_nm"], errors="coerce").notna()]
    a = pd.to_numeric(long["angle_deg"], errors="coerce")
    even = np.isclose(np.mod(a, 2.0), 0.0) & (a >= 0) & (a <= 358)
    long = long[even].copy()
    long["angle_deg"] = a[even]
    return long, ""


def agreement(long: pd.DataFrame) -> pd.DataFrame:
    """Pearson r and RMS difference per trial × variant (003 §4.4.4)."""
    from scipy import stats

    gb = long.groupby(["trial_id", "variant"], sort=True)
    codes = gb.ngroup().to_numpy(dtype=float)
    valid = np.isfinite(codes)
    if not valid.any():
        return pd.DataFrame([], columns=AGREEMENT_COLUMNS)
    # the rows of group 0, 1, … (sorted keys), each group's rows in their table order
    order = np.flatnonzero(valid)[np.argsort(codes[valid], kind="stable")]
    code = codes[order].astype(np.int64)
    n_groups = int(code[-1]) + 1
    m_all = long["measured_torque_nm"].to_numpy(float)[order]
    y_all = long["model_torque_nm"].to_numpy(float)[order]
    ok = np.isfinite(m_all) & np.isfinite(y_all)
    sizes = np.bincount(code, minlength=n_groups)
    firsts = order[np.r_[0, np.cumsum(sizes)[:-1]]]
    n_ok = np.bincount(code[ok], minlength=n_groups)
    m_ok, y_ok = m_all[ok], y_all[ok]
    start_ok = np.r_[0, np.cumsum(n_ok)[:-1]]
    rms = np.full(n_groups, np.nan)
    msd = np.full(n_groups, np.nan)
    constant = np.zeros(n_groups, bool)
    r = np.full(n_groups, np.nan)
    # groups with the same number of bins as one 2-D array: every statistic is the same
    # reduction along the last axis as on the group alone
    for length in np.unique(n_ok[n_ok >= 3]):
        gs = np.flatnonzero(n_ok == length)
        idx = start_ok[gs][:, None] + np.arange(length)
        m, y = m_ok[idx], y_ok[idx]
        diff = y - m
        msd[gs] = np.mean(diff**2, axis=1)
        rms[gs] = np.sqrt(msd[gs])
        const = (np.std(m, axis=1) == 0) | (np.std(y, axis=1) == 0)
        constant[gs] = const
        if (~const).any():
            r[gs[~const]] = stats.pearsonr(m[~const], y[~const], axis=1).statistic
    rows = []
    first_keys = long[KEYS].iloc[firsts].itertuples(index=False, name=None)
    variants = long["variant"].to_numpy()[firsts]
    for k, (keys, variant) in enumerate(zip(first_keys, variants)):
        nb = int(n_ok[k])
        row = dict(zip(KEYS, keys)) | {"variant": variant, "n_bins": nb}
        if nb < 3:
            rows.append(row | {"status": f"{nb} bins with both profiles"})
            continue
        row.update(rms_nm=float(rms[k]), mean_sq_diff_nm2=float(msd[k]))
        if constant[k]:
            rows.append(row | {"status": "a constant profile: r undefined"})
            continue
        # descriptive: bins are not units
        rows.append(row | {"pearson_r": float(r[k]), "status": "ok"})
    return pd.DataFrame(rows, columns=AGREEMENT_COLUMNS)


def _paired_over_subjects(a: np.ndarray, b: np.ndarray) -> dict:
    """Paired t-test of two variants' per-subject values, or why it is not estimable."""
    if a.size - 1 < MIN_RESIDUAL_DF:
        return {"status": "not estimable",
                "reason": f"{a.size} subject(s) leave {max(a.size - 1, 0)} degree(s) of freedom; "
                          f"at least {MIN_RESIDUAL_DF} are needed"}
    scale = float(np.mean(np.abs(a) + np.abs(b)) / 2.0)
    if spread_is_noise(a - b, a, b, resolution=MODEL_RTOL * scale):   # modelled values
        return {"status": "not estimable",
                "reason": "the variants differ by the same amount for every subject: t has no "
                          "error term"}
    t = paired_ttest(a, b)
    out = {"t": float(t["T"]), "df": float(t["dof"]), "p": float(t["p_val"]),
           "cohen_d": float(np.sign(np.mean(a - b)) * t["cohen_d"]),   # signed d_av
           "status": "ok", "reason": ""}
    out["report"] = t_report(out["t"], out["df"], out["p"], d=out["cohen_d"], n=int(a.size))
    return out


def variant_tests(long: pd.DataFrame, alpha: float = 0.05) -> pd.DataFrame:
    """Paired t-tests over subjects between every pair of variants (000 §3, at the subject
    level): one mean squared difference per subject and variant, over the (trial, bin) points
    both variants have."""
    variants = sorted(long["variant"].dropna().unique())
    rows = []
    sq = ((long["model_torque_nm"] - long["measured_torque_nm"]) ** 2).to_numpy(float)
    keep = np.isfinite(sq)
    # the keys as integer codes in their sorted order (what the pivot's sorted index and the
    # groupby by subject see, without comparing strings): the same cells, order and means
    codes, uniques = {}, {}
    for k in ("subject", "trial_id", "variant", "muscle"):
        codes[k], uniques[k] = pd.factorize(long[k], sort=True)
        codes[k] = codes[k][keep]
    keys = (codes["subject"] >= 0) & (codes["trial_id"] >= 0) & (codes["variant"] >= 0)
    cells = pd.DataFrame({"subject": codes["subject"][keys], "trial_id": codes["trial_id"][keys],
                          "angle_deg": long["angle_deg"].to_numpy()[keep][keys],
                          "variant": codes["variant"][keys], "sq": sq[keep][keys]})
    code_of = {v: k for k, v in enumerate(uniques["variant"])}
    muscle = codes["muscle"][keys]
    groups = [("all", cells)] + [(uniques["muscle"][m], cells[muscle == m])
                                 for m in np.unique(muscle[muscle >= 0])]
    wides = {}
    for i, va in enumerate(variants):
        for vb in variants[i + 1:]:
            for muscle_name, g in groups:
                if muscle_name not in wides:
                    wides[muscle_name] = g.pivot_table(
                        index=["subject", "trial_id", "angle_deg"], columns="variant",
                        values="sq", aggfunc="mean")
                wide = wides[muscle_name]
                ca, cb = code_of[va], code_of[vb]
                if ca not in wide.columns or cb not in wide.columns:
                    continue
                both = wide[[ca, cb]].dropna()
                per_subject = both.groupby(level="subject").mean()
                a, b = per_subject[ca].to_numpy(float), per_subject[cb].to_numpy(float)
                row = {"muscle": muscle_name, "unit": SUBJECT, "n_units": int(a.size),
                       "n_trials": int(both.index.get_level_values("trial_id").nunique()),
                       "variant_a": va, "variant_b": vb,
                       "mean_sq_a": float(a.mean()) if a.size else math.nan,
                       "mean_sq_b": float(b.mean()) if b.size else math.nan,
                       "mean_difference": float((a - b).mean()) if a.size else math.nan,
                       "report": ""}
                row |= _paired_over_subjects(a, b)
                p = row.get("p", math.nan)
                row["significant"] = bool(np.isfinite(p) and p < alpha)
                row["better"] = (va if row["mean_difference"] < 0 else vb) \
                    if row["significant"] else ""
                rows.append(row)
    return pd.DataFrame(rows, columns=TEST_COLUMNS)


def representative_levels(agree: pd.DataFrame, n_levels: int) -> pd.DataFrame:
    """Per muscle, the ``n_levels`` stimulation-angle pairs (set onset–offset) measured in the
    most subjects (003 §4.4.4: "representative angles were chosen that gave the largest number
    of subjects using those angles"); ties broken by the number of trials, then the angles."""
    a = agree[agree["pearson_r"].notna()].copy()
    if a.empty:
        return pd.DataFrame(columns=["muscle", "level", "n_subjects", "n_trials"])
    a["level"] = [f"{float(on):g}–{float(off):g}" for on, off in zip(a["onset_deg"], a["offset_deg"])]
    counts = a.groupby(["muscle", "level"]).agg(n_subjects=("subject", "nunique"),
                                                n_trials=("trial_id", "nunique"),
                                                onset=("onset_deg", "first"),
                                                offset=("offset_deg", "first")).reset_index()
    counts = counts.sort_values(["muscle", "n_subjects", "n_trials", "onset", "offset"],
                                ascending=[True, False, False, True, True])
    return counts.groupby("muscle", sort=True).head(n_levels).reset_index(drop=True)
