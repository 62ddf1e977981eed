"""The bundled muscle model as the muscle generator (issue 5 item 7; simulator_cycling.md §2.2)."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
from scipy import integrate

from ...muscle.cycling import CyclingGeometry
from ...muscle.cycling import leg_kinematics as model_kinematics
from ...muscle.cycling import muscle_units, unit_geometry
from ...muscle.params import default_cycling
from ...muscle.quadriceps import (MTUBatch, compile_scalar_rhs, isometric_equilibrium,
                                  mtu_state)
from .constants import NOMINAL_RPM
from .kinetics import generalised_forces
from .leg import LegGeometry, cached_kinematics
from .muscles import MuscleParams, activation

__all__ = ["MUSCLE_MODELS", "DEFAULT_MUSCLE_MODEL", "HILL_A_MIN", "HILL_REF_HIP_DEG",
           "HILL_REF_KNEE_DEG", "HILL_TABLE_DT_S", "HILL_OUTPUT_DT_S", "HILL_TCRIT", "HILL_LEAD_S",
           "HILL_PRE_S", "HILL_POST_TAU", "check_muscle_model", "hill_unit_geometry", "HillTrial",
           "hill_steady_state_profile", "hill_quasi_static_profile", "hill_isometric_unit_torque"]


#: Muscle generators: ``"hill"`` — the bundled Hill model of ``pipeline.muscle`` (default);
#: ``"static"`` — the static law strength · fatigue · activation · Gaussian force–length.
MUSCLE_MODELS = ("hill", "static")
DEFAULT_MUSCLE_MODEL = "hill"
#: The model's resting activation floor (Eq. 4.2.2.4 a_min). Small, so an unstimulated
#: group adds < 0.02 N·m; non-zero so the lengthening branch (Eq. 4.2.2.2) stays defined.
HILL_A_MIN = 0.001
#: Reference posture for converting a group's ``strength_nm`` into the model's F0: the peak
#: isometric primary-joint moment at full activation over knee 0–120° (hip 60°; quadriceps and
#: hamstrings) or hip 0–120° (knee 60°; gluteals). Fixed, so strength does not depend on the seat.
HILL_REF_HIP_DEG, HILL_REF_KNEE_DEG = 60.0, 60.0
HILL_TABLE_DT_S = 0.005       # time step of the muscle–tendon length (cubic Hermite) table
HILL_OUTPUT_DT_S = 0.001      # time step of the fibre-length output (linear in between)
HILL_TCRIT = False
HILL_LEAD_S = 1.0             # the ODE starts at most this long before the first time asked for
HILL_PRE_S = 0.3              # ... and this long before the first activation rise
HILL_POST_TAU = 8.0           # it ends this many fall time constants after the last fall


def check_muscle_model(model: str) -> str:
    """``model`` if it names a generator of :data:`MUSCLE_MODELS`, else a ValueError."""
    if model not in MUSCLE_MODELS:
        raise ValueError(f"muscle_model must be one of {MUSCLE_MODELS}, not {model!r}")
    return model


@lru_cache(maxsize=None)
def _hill_group(muscle: str):
    """The model's units of one group at literature constants, their batch, and the F0 scale
    (model moment per N·m of ``strength_nm``)."""
    params = default_cycling()
    units = [u for _, u in muscle_units(params, [muscle])]
    q = params.muscles.quadriceps
    batch = MTUBatch.from_params(units, q.hill, q.force_length, q.sarcomere)
    sweep = np.linspace(0.0, 120.0, 481)
    if muscle == "gluteals":
        knee, hip = np.full_like(sweep, HILL_REF_KNEE_DEG), sweep
    else:
        knee, hip = sweep, np.full_like(sweep, HILL_REF_HIP_DEG)
    geo = [unit_geometry(params, u, knee, hip) for u in units]
    l_mt = np.stack([g[0] for g in geo], axis=1)
    force = isometric_equilibrium(batch, l_mt, np.ones_like(l_mt))["tendon_force"]
    if muscle == "gluteals":
        moment = (force * np.stack([g[2] for g in geo], axis=1)).sum(axis=1)
    else:
        moment = (force * np.stack([g[1] for g in geo], axis=1)).sum(axis=1)
        moment = -moment if muscle == "hamstrings" else moment     # knee flexion moment
    return params, units, batch, float(moment.max())


def _model_geometry(geom: LegGeometry):
    return CyclingGeometry(geom.thigh_m, geom.shank_m, geom.crank_m, geom.hip_x_m, geom.hip_y_m)


def hill_unit_geometry(geom: LegGeometry, muscle: str, crank_deg) -> dict:
    """Muscle–tendon lengths ``l_mt`` (n, units), their crank-angle derivatives ``dl_dphi`` (m/rad)
    and the signed knee/hip moment arms (+ extension) of the group's model units at crank angles,
    from ``pipeline.muscle``' closed-form leg geometry (the same closed form as
    :func:`leg_kinematics`, checked equal in the tests)."""
    params, units, _, _ = _hill_group(muscle)
    kin = model_kinematics(_model_geometry(geom), crank_deg, geom.trunk_recline_deg)
    geo = [unit_geometry(params, u, kin["knee_flexion_deg"], kin["hip_flexion_deg"]) for u in units]
    knee_arm = np.stack([g[1] for g in geo], axis=-1)
    hip_arm = np.stack([g[2] for g in geo], axis=-1)
    # an extensor lengthens with flexion: d l_mt / d flexion = its extension arm
    dl = knee_arm * kin["dknee_dphi"][..., None] + hip_arm * kin["dhip_dphi"][..., None]
    return {"l_mt": np.stack([g[0] for g in geo], axis=-1), "dl_dphi": dl,
            "knee_arm": knee_arm, "hip_arm": hip_arm}


def _activation_events(on_s, off_s, muscle: MuscleParams, t0: float, a_min: float | None = None):
    """Eq. 4.2.2.4 switching events for the model with floor ``a_min``: ``a = a_min + (1 − a_min)·
    a_sim`` with ``a_sim`` the simulator's :func:`activation` (exact: both satisfy the same
    first-order equations). Returns lists ``(E, T, IT, A)`` (event time, target, 1/tau, value)
    starting with a resting event at ``t0``."""
    a_min = HILL_A_MIN if a_min is None else a_min
    on = np.asarray(on_s, dtype=float)
    off = np.asarray(off_s, dtype=float)
    ev, tgt, tau = [t0], [a_min], [muscle.tau_fall_s]
    if on.size:
        rise = on + muscle.delay_on_s
        fall = np.maximum(off + muscle.delay_off_s, rise)
        for r, f in zip(rise, fall):
            ev += [float(r), float(f)]
            tgt += [1.0, a_min]
            tau += [muscle.tau_rise_s, muscle.tau_fall_s]
    a_sim = activation(np.asarray(ev, dtype=float), on, off, muscle)
    a_ev = a_min + (1.0 - a_min) * a_sim
    a_ev[0] = a_min + (1.0 - a_min) * a_sim[0]
    return [float(x) for x in ev], tgt, [1.0 / x for x in tau], [float(x) for x in a_ev]


def _hill_activation(events, t) -> np.ndarray:
    ev, tgt, it, a_ev = (np.asarray(x, dtype=float) for x in events)
    t = np.asarray(t, dtype=float)
    k = np.clip(np.searchsorted(ev, t, side="right") - 1, 0, ev.size - 1)
    with np.errstate(over="ignore", invalid="ignore"):
        return tgt[k] + (a_ev[k] - tgt[k]) * np.exp((ev[k] - t) * it[k])


class HillTrial:
    """The model's state of one group over a time span: fibre lengths from the fibre ODE
    (LSODA on ``pipeline.muscle``' generated right-hand side) on a :data:`HILL_TABLE_DT_S` grid,
    driven by the muscle–tendon lengths at the true crank angles ``theta_fn(t)`` (with the
    crank's ripple) and by activation from the bursts. :meth:`moments` gives the knee/hip
    extension moments at any time in the span for ``strength_nm`` (fibre length interpolated
    linearly between grid points, everything else exact at the query time). The normalised
    Hill dynamics do not depend on F0 (tendon stiffness ∝ F0, a ∝ F0), so scaling strength —
    by the subject, the day or fatigue — scales the moments exactly."""

    def __init__(self, geom: LegGeometry, muscle: MuscleParams, theta_fn, omega_fn, on_s, off_s,
                 t_start: float, t_end: float):
        params, units, batch, ref = _hill_group(muscle.muscle)
        self.geom, self.muscle, self.batch, self.theta_fn = geom, muscle, batch, theta_fn
        self.scale = muscle.strength_nm / ref
        on = np.asarray(on_s, dtype=float)
        off = np.asarray(off_s, dtype=float)
        self.events = _activation_events(on, off, muscle, t_start - HILL_LEAD_S - 1.0)
        # The fibre ODE runs over the active window only: from HILL_PRE_S before the first rise
        # to HILL_POST_TAU fall time constants after the last fall. Outside it the muscle is at
        # rest (activation ≈ a_min) and is taken at its isometric equilibrium (quasi-static).
        if on.size == 0:
            self.t_grid = None
            return
        rise = on + muscle.delay_on_s
        fall = np.maximum(off + muscle.delay_off_s, rise)
        t0 = max(t_start - HILL_LEAD_S, float(rise.min()) - HILL_PRE_S)
        t1 = min(t_end, float(fall.max()) + HILL_POST_TAU * muscle.tau_fall_s)
        if t1 <= t0:
            self.t_grid = None
            return
        n = int(math.ceil((t1 - t0) / HILL_TABLE_DT_S)) + 2
        tg = t0 + np.arange(n) * HILL_TABLE_DT_S
        t_out = t0 + np.arange(int(math.ceil((t1 - t0) / HILL_OUTPUT_DT_S)) + 1) * HILL_OUTPUT_DT_S
        ug = hill_unit_geometry(geom, muscle.muscle, np.mod(theta_fn(tg), 360.0))
        dl_dt = ug["dl_dphi"] * np.deg2rad(omega_fn(tg))[:, None]
        ns = {"T0": t0, "RATE": 1.0 / HILL_TABLE_DT_S, "NM": n - 2,
              "E": self.events[0], "TG": self.events[1], "IT": self.events[2], "AE": self.events[3]}
        pro = ["u = (t - T0) * RATE", "i = int(u)", "i = 0 if i < 0 else (NM if i > NM else i)",
               "s = u - i", "s2 = s * s", "s3 = s2 * s", "h00 = 2.0 * s3 - 3.0 * s2 + 1.0",
               "h10 = s3 - 2.0 * s2 + s", "h01 = 3.0 * s2 - 2.0 * s3", "h11 = s3 - s2",
               "k = bisect_right(E, t) - 1", "k = 0 if k < 0 else k",
               "g = TG[k] + (AE[k] - TG[k]) * exp((E[k] - t) * IT[k])"]
        lmt = []
        for j in range(len(units)):
            ns[f"P{j}"] = ug["l_mt"][:, j].tolist()
            ns[f"D{j}"] = (dl_dt[:, j] * HILL_TABLE_DT_S).tolist()
            lmt.append(f"h00 * P{j}[i] + h10 * D{j}[i] + h01 * P{j}[i + 1] + h11 * D{j}[i + 1]")
        rhs = compile_scalar_rhs(batch, "\n".join(pro), lmt, ["g"] * len(units), ns)
        a0 = _hill_activation(self.events, t0)
        y0 = isometric_equilibrium(batch, ug["l_mt"][0], np.full(len(units), float(a0)))["fibre_length"]
        self.t_grid = t_out
        kw = {}
        if HILL_TCRIT:
            ev = np.concatenate([rise, fall])
            kw["tcrit"] = np.sort(ev[(ev > t0) & (ev < t1)])
        self.fibre = integrate.odeint(rhs, y0, t_out, rtol=1e-6, atol=1e-9, ml=0, mu=0, mxstep=100000, **kw)

    def moments(self, t, kin_theta=None) -> tuple[np.ndarray, np.ndarray]:
        """Knee- and hip-extension moments (N·m) of the group at times ``t`` (full strength)."""
        t = np.asarray(t, dtype=float)
        theta = self.theta_fn(t) if kin_theta is None else kin_theta
        ug = hill_unit_geometry(self.geom, self.muscle.muscle, np.mod(theta, 360.0))
        a = np.broadcast_to(_hill_activation(self.events, t)[..., None], ug["l_mt"].shape)
        force = np.empty(ug["l_mt"].shape)
        inside = np.zeros(t.shape, dtype=bool)
        if self.t_grid is not None:
            inside = (t >= self.t_grid[0]) & (t <= self.t_grid[-1])
        if inside.any():
            l_f = np.stack([np.interp(t[inside], self.t_grid, self.fibre[:, j])
                            for j in range(self.fibre.shape[1])], axis=-1)
            force[inside] = mtu_state(self.batch, l_f, ug["l_mt"][inside], a[inside])["tendon_force"]
        if (~inside).any():
            force[~inside] = isometric_equilibrium(self.batch, ug["l_mt"][~inside], a[~inside])["tendon_force"]
        force = force * self.scale
        return (force * ug["knee_arm"]).sum(axis=-1), (force * ug["hip_arm"]).sum(axis=-1)


def hill_steady_state_profile(geom: LegGeometry, muscle: MuscleParams, onset_deg: float,
                              offset_deg: float, rpm: float = NOMINAL_RPM, n_per_rev: int = 360,
                              n_rev: int = 2) -> np.ndarray:
    """Net crank torque (N·m, at full ``strength_nm``) of the Hill generator at crank angles
    ``arange(n_per_rev)·360/n_per_rev``: constant ``rpm``, ideal switching exactly at the firing
    angles, one burst before revolution 0 and ``n_rev`` revolutions, the last one kept (the
    transient has decayed: the activation carried over a revolution is < 1 % and the fibres
    follow within ~0.1 s).
    Cached per geometry, muscle shape, angles and speed; linear in strength."""
    unit = _hill_profile(geom, replace(muscle, strength_nm=1.0), float(onset_deg) % 360.0,
                         float(offset_deg) % 360.0, float(rpm), int(n_per_rev), int(n_rev))
    return muscle.strength_nm * unit


@lru_cache(maxsize=20000)
def _hill_profile(geom, muscle, onset_deg, offset_deg, rpm, n_per_rev, n_rev):
    omega = rpm * 6.0
    period = 360.0 / omega
    k = np.arange(-1, n_rev + 1)
    on = onset_deg / omega + k * period
    off = on + ((offset_deg - onset_deg) % 360.0) / omega
    theta_fn = lambda t: omega * np.asarray(t, dtype=float)
    omega_fn = lambda t: np.full(np.shape(t), omega)
    t_last = (n_rev - 1) * period + np.arange(n_per_rev) * period / n_per_rev
    trial = HillTrial(geom, muscle, theta_fn, omega_fn, on, off, -period, n_rev * period)
    m_knee, m_hip = trial.moments(t_last)
    kin = cached_kinematics(geom, n_per_rev)
    q_t, q_s = generalised_forces({"knee_ext": m_knee, "hip_ext": m_hip}, kin, None, geom.thigh_m)
    out = q_t * kin["dq_t"] + q_s * kin["dq_s"]
    out.setflags(write=False)
    return out


def hill_quasi_static_profile(geom: LegGeometry, muscle: MuscleParams, onset_deg: float,
                              offset_deg: float, rpm: float = NOMINAL_RPM, n_per_rev: int = 360) -> np.ndarray:
    """Steady-state activation (Eq. 4.2.2.4, ideal switching at the firing angles) × the units'
    isometric crank torque at full activation × strength: a cheap, quasi-static stand-in for
    :func:`hill_steady_state_profile` (no force–velocity, no fibre dynamics), used only to size
    and phase the crank's muscle-driven speed ripple, whose gain is itself a made-up constant."""
    omega = rpm * 6.0
    period = 360.0 / omega
    t = (2 * n_per_rev + np.arange(n_per_rev)) * (period / n_per_rev)
    on = (onset_deg % 360.0) / omega + np.arange(-1, 4) * period
    off = on + ((offset_deg - onset_deg) % 360.0) / omega
    a = activation(t, on, off, muscle)
    return muscle.strength_nm * a * _hill_iso_cached(geom, muscle.muscle, n_per_rev)


@lru_cache(maxsize=512)
def _hill_iso_cached(geom, muscle, n_per_rev):
    out = hill_isometric_unit_torque(geom, muscle, n_per_rev)
    out.setflags(write=False)
    return out


def hill_isometric_unit_torque(geom: LegGeometry, muscle: str, n_per_rev: int = 720) -> np.ndarray:
    """Crank torque (N·m per N·m of strength) of the group's model units held isometric at full
    activation at each crank angle: the sign of the group's torque per unit activation, used for
    its propulsive arc."""
    _, _, batch, ref = _hill_group(muscle)
    ug = hill_unit_geometry(geom, muscle, np.arange(n_per_rev) * (360.0 / n_per_rev))
    force = isometric_equilibrium(batch, ug["l_mt"], np.ones_like(ug["l_mt"]))["tendon_force"] / ref
    kin = cached_kinematics(geom, n_per_rev)
    q_t, q_s = generalised_forces({"knee_ext": (force * ug["knee_arm"]).sum(axis=1),
                                   "hip_ext": (force * ug["hip_arm"]).sum(axis=1)}, kin, None, geom.thigh_m)
    return q_t * kin["dq_t"] + q_s * kin["dq_s"]
