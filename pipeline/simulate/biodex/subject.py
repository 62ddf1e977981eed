"""One subject's three Biodex sessions written to the study folder, with their truth tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ...io import write_ads
from ..common import SimOutput, SubjectSpec, ads_name, calibration_name, trial_row
from .constants import CHANNELS, POOR_CALIBRATION, SESSIONS
from .leg import draw_subject
from .measurement import draw_calibration, draw_day, measure, scale_noise
from .plans import plan_subject
from .torque_generator import TorqueModel
from .trial import simulate_trial
from .truth import WEIGHT_FIELDS, calibration_truth, contraction_truth, trial_truth

__all__ = ["simulate_subject"]


def simulate_subject(spec: SubjectSpec, rng: np.random.Generator, out_dir: Path, scale: str,
                     compress: bool, torque_model: TorqueModel | None = None,
                     noise_scale: float = 1.0) -> SimOutput:
    """Write one subject's three Biodex sessions; return trials.csv rows and ``biodex_*`` truth.

    ``noise_scale`` multiplies the days' white torque, angle, current and voltage noise."""
    out_dir = Path(out_dir)
    p = draw_subject(spec, rng)
    cal_iso = draw_calibration(rng, poor=(spec.index, "isometric") == POOR_CALIBRATION)
    cal_isok = draw_calibration(rng, poor=(spec.index, "isokinetic") == POOR_CALIBRATION)
    day_iso = scale_noise(draw_day(rng), noise_scale)
    day_isok = scale_noise(draw_day(rng, hum=True if spec.index == 0 else None),  # the study always has hum
                           noise_scale)
    # The fatigue protocol followed the isometric session on the same day (003 §4.3.4).
    cals = {"isometric": cal_iso, "fatigue": cal_iso, "isokinetic": cal_isok}
    days = {"isometric": day_iso, "fatigue": day_iso, "isokinetic": day_isok}
    plans = plan_subject(spec, p, rng, scale)

    out = SimOutput()
    contractions, trials, spikes_rows = [], [], []
    for session in SESSIONS:
        cal, day = cals[session], days[session]
        cal.table.write(out_dir / calibration_name(spec.subject, session))
        for plan in plans[session]:
            signals = simulate_trial(plan, p, rng, torque_model)
            counts, spikes = measure(signals, plan, cal, day, rng)
            name = ads_name(spec.subject, session, plan.trial, compress)
            header = {"subject": spec.subject, "session": session, "trial": plan.trial,
                      "rate_hz": plan.rate_hz, "time0_s": float(plan.time0_s),
                      "mode": ("isometric" if plan.motion is None else "isokinetic")
                      + ("" if plan.active else " passive")}
            write_ads(out_dir / name, header, CHANNELS, counts, compress)
            row = trial_row(subject=spec.subject, session=session, trial=plan.trial, file=name,
                            calibration=calibration_name(spec.subject, session),
                            active=int(plan.active),
                            angle_deg=plan.angle_deg if plan.angle_deg is not None else "",
                            velocity_dps=plan.velocity_dps,
                            reference_current_ma=p.reference_current_ma)
            if plan.time_min is not None:
                row["time_min"] = plan.time_min
            out.trials.append(row)
            contractions.extend(contraction_truth(plan, signals, spec.subject))
            trials.append(trial_truth(plan, signals, p, day, spikes))
            spikes_rows.extend(dict(subject=spec.subject, session=session, trial=plan.trial, **s)
                               for s in spikes)

    out.add_truth("biodex_contractions", pd.DataFrame(contractions))
    out.add_truth("biodex_trials", pd.DataFrame(trials))
    params = {k: getattr(p, k) for k in p.__dataclass_fields__}
    out.add_truth("biodex_weight", pd.DataFrame([{"subject": p.subject,
                                                  **{k: params[k] for k in WEIGHT_FIELDS}}]))
    out.add_truth("biodex_muscle", pd.DataFrame([{k: v for k, v in params.items()
                                                  if k not in WEIGHT_FIELDS}]))
    out.add_truth("biodex_calibration", pd.DataFrame(
        [calibration_truth(spec.subject, s, cals[s], days[s]) for s in SESSIONS]))
    out.add_truth("biodex_spikes", pd.DataFrame(
        spikes_rows, columns=["subject", "session", "trial", "sample", "time_s", "amplitude_nm"]))
    return out
