"""What the two computers record in one trial: Computer 1's packets and log, Computer 2's samples.

Computer 1 (raw-formats §6) receives the MOTOmed's packets at irregular times and switches the
stimulation at its own packet times; Computer 2 (raw-formats §2) samples the pedal transducers,
the stimulation and the crank switch at 250 Hz on its own clock (003 §4.4.1). Each step draws
from the trial's random stream in a fixed order (:func:`~.trial.simulate_trial`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from ..common import volts_to_counts
from .clocks import c1_packet_times, c1_to_c2, c2_to_c1, true_crank_angle_deg
from .constants import (C2_CHANNELS, C2_RATE_HZ, CRANK_COUNTS_PER_REV, CRANK_DEG_PER_COUNT,
                        MOTOR_CURRENT_TRANSDUCER, POT_GAP_DEG, STIM_COLUMNS, SWITCH_ANGLE_DEG,
                        SWITCH_LOW_WIDTH_DEG, VELOCITY_TRANSDUCER)
from .hill import HillTrial
from .kinetics import shear_normal
from .muscles import stimulation_flags
from .physics import leg_forces
from .spec import TrialSpec

__all__ = ["Packets", "stimulation_period", "c1_packets", "c1_log", "C2Samples", "c2_samples",
           "c2_noise"]

_B25, _A25 = signal.butter(2, 25.0 / (C2_RATE_HZ / 2))                # the 25 Hz analogue filters
_NOISE_GAIN = float(np.sqrt(np.sum(signal.lfilter(_B25, _A25, np.r_[1.0, np.zeros(999)]) ** 2)))


@dataclass(frozen=True)
class Packets:
    """Computer 1's packets over the pre-roll and the log, and the bursts they switched (C1 s).

    ``on_idx``/``off_idx`` index the packets that switched stimulation on/off; ``on_s``/``off_s``
    are the bursts' on/off times (``off_s`` is ``inf`` for a burst never switched off).
    """

    t_s: np.ndarray
    info: dict                  # c1_packet_times': dropped_s (lost packets' times), n_stalls
    crank_counts: np.ndarray
    gate: np.ndarray            # the stimulation period open at the packet
    flags: np.ndarray           # stimulation on after the packet
    on_idx: np.ndarray
    off_idx: np.ndarray
    on_s: np.ndarray
    off_s: np.ndarray


def stimulation_period(spec: TrialSpec) -> tuple[float, float]:
    """The trial's stimulation period on C1's clock (s), ``(-inf, inf)`` where it is open-ended."""
    lo = -math.inf if spec.gate_on_c1_s is None else spec.gate_on_c1_s
    hi = math.inf if spec.gate_off_c1_s is None else spec.gate_off_c1_s
    return lo, hi


def c1_packets(spec: TrialSpec, crank_row: dict, rng: np.random.Generator) -> Packets:
    """Packets over a pre-roll (LabVIEW runs before logging starts) and the log; the crank counts
    they carry and the stimulation Computer 1 switches at them (on in [onset, offset))."""
    t_pk, pk_info = c1_packet_times(rng, spec.rec_start_c1_s - spec.pre_roll_s, spec.rec_end_c1_s + 1.0,
                                    spec.drop_prob, spec.stall_at_c1_s, spec.stall_ms)
    theta_pk = true_crank_angle_deg(crank_row, t_pk)
    crank_counts = np.floor(np.mod(theta_pk, 360.0) / CRANK_DEG_PER_COUNT).astype(np.int64) % CRANK_COUNTS_PER_REV
    if spec.muscle is not None:
        lo, hi = stimulation_period(spec)
        gate = (t_pk >= lo) & (t_pk < hi)
        flags = stimulation_flags(crank_counts * CRANK_DEG_PER_COUNT, spec.onset_deg, spec.offset_deg, gate)
    else:
        gate = np.zeros(t_pk.size, dtype=bool)
        flags = np.zeros(t_pk.size, dtype=bool)
    prev = np.r_[False, flags[:-1]]
    on_idx = np.nonzero(flags & ~prev)[0]
    off_idx = np.nonzero(~flags & prev)[0]
    on_t = t_pk[on_idx]
    off_t = np.full(on_t.size, math.inf)
    off_t[: off_idx.size] = t_pk[off_idx]
    return Packets(t_pk, pk_info, crank_counts, gate, flags, on_idx, off_idx, on_t, off_t)


def c1_log(spec: TrialSpec, crank_row: dict, packets: Packets, hill: HillTrial | None,
           rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Computer 1's log: packet times (ms, 0.1 ms steps) and the columns of raw-formats §6 —
    crank counts, velocity and motor current readings (with their noise), the stim flags."""
    t_pk = packets.t_s
    in_rec = (t_pk >= spec.rec_start_c1_s) & (t_pk <= spec.rec_end_c1_s)
    phys_pk = leg_forces(spec, crank_row, t_pk[in_rec], packets.on_s, packets.off_s, hill=hill)
    rpm = phys_pk["omega_dps"] / 6.0 + rng.normal(0.0, spec.velocity_noise_rpm, phys_pk["omega_dps"].size)
    load_nm = sum(phys_pk[s]["active"]["crank_torque_nm"] + phys_pk[s]["passive"]["crank_torque_nm"]
                  for s in ("r", "l"))
    motor_a = spec.motor_idle_a - spec.motor_a_per_nm * load_nm + rng.normal(0.0, spec.motor_current_noise_a, load_nm.size)
    c1_cols = {
        "crank": packets.crank_counts[in_rec],
        "velocity": np.round(VELOCITY_TRANSDUCER.to_reading(rpm)).astype(np.int64),
        "motor_current": np.round(MOTOR_CURRENT_TRANSDUCER.to_reading(motor_a)).astype(np.int64),
    }
    muscle_name = spec.muscle.muscle if spec.muscle is not None else None
    for m, col in STIM_COLUMNS.items():
        c1_cols[col] = (packets.flags[in_rec] & (m == muscle_name)).astype(np.int64)
    c1_time_ms = np.round(t_pk[in_rec] * 1e4) / 10.0
    return c1_time_ms, c1_cols


@dataclass(frozen=True)
class C2Samples:
    """Computer 2's noise-free recording: ``volts`` (n, channels of :data:`C2_CHANNELS`) at its
    sample times on its own clock (``t_c2_s``, from ``time0_s``) and on Computer 1's (``t_c1_s``);
    ``arrays``: the noise-free signals behind them (for tests)."""

    time0_s: float
    t_c2_s: np.ndarray
    t_c1_s: np.ndarray
    volts: np.ndarray
    arrays: dict


def c2_samples(spec: TrialSpec, crank_row: dict, packets: Packets, hill: HillTrial | None,
               rng: np.random.Generator) -> C2Samples:
    """Computer 2 at 250 Hz on its own clock: pedal forces and potentiometers of both legs, the
    stimulation and the crank switch, before noise."""
    time0 = round(float(c1_to_c2(spec.c2_start_c1_s, spec.clock)), 6)
    n2 = int(round((spec.c2_end_c1_s - spec.c2_start_c1_s) * C2_RATE_HZ))
    t2_c2 = time0 + np.arange(n2) / C2_RATE_HZ
    t2 = c2_to_c1(t2_c2, spec.clock)
    ph = leg_forces(spec, crank_row, t2, packets.on_s, packets.off_s, hill=hill)
    volts = np.empty((n2, len(C2_CHANNELS)))
    arrays = {"t_c1_s": t2, "crank_deg": ph["theta"], "omega_dps": ph["omega_dps"]}
    for side in ("r", "l"):
        _pedal_channels(spec, ph[side], side, rng, volts, arrays)
    _digital_channels(spec, ph["theta"], t2, packets, volts, arrays)
    return C2Samples(time0, t2_c2, t2, volts, arrays)


def _pedal_channels(spec: TrialSpec, s: dict, side: str, rng: np.random.Generator,
                    volts: np.ndarray, arrays: dict) -> None:
    """One pedal's shear and normal force transducers and its potentiometer (garbage in the
    wiper's 10° dead band, 003 §4.4.4), written into ``volts`` and ``arrays``."""
    n2 = volts.shape[0]
    fx = s["active"]["fx"] + s["passive"]["fx"]
    fy = s["active"]["fy_down"] + s["passive"]["fy_down"]
    p_abs = s["kin"]["pedal_abs_deg"]
    shear, normal = shear_normal(fx, fy, p_abs)
    beta = np.mod(p_abs - s["phi"], 360.0)
    v_lo, v_hi = spec.pot_volts[side]
    pot = np.where(beta >= POT_GAP_DEG,
                   v_hi - (beta - POT_GAP_DEG) / (360.0 - POT_GAP_DEG) * (v_hi - v_lo),
                   v_lo + beta / POT_GAP_DEG * (v_hi - v_lo) + rng.uniform(-1.0, 1.0, n2))
    volts[:, C2_CHANNELS.index(f"shear_{side}")] = spec.transducers[f"shear_{side}"].to_reading(shear)
    volts[:, C2_CHANNELS.index(f"normal_{side}")] = spec.transducers[f"normal_{side}"].to_reading(normal)
    volts[:, C2_CHANNELS.index(f"pedal_{side}")] = pot
    arrays.update({f"fx_{side}": fx, f"fy_down_{side}": fy, f"shear_{side}": shear,
                   f"normal_{side}": normal, f"pedal_abs_{side}": p_abs, f"beta_{side}": beta,
                   f"torque_{side}": s["active"]["crank_torque_nm"] + s["passive"]["crank_torque_nm"],
                   f"passive_torque_{side}": s["passive"]["crank_torque_nm"],
                   f"net_torque_{side}": s["active"]["crank_torque_nm"]})


def _digital_channels(spec: TrialSpec, theta: np.ndarray, t2: np.ndarray, packets: Packets,
                      volts: np.ndarray, arrays: dict) -> None:
    """The stim channel (high while a burst is on) and the crank switch (low for 30° from 320°,
    raw-formats §2; ``drop_switch_edges`` suppresses pulses), written into ``volts``/``arrays``."""
    n2 = volts.shape[0]
    stim_on = np.zeros(n2, dtype=bool)
    for a, b in zip(packets.on_s, packets.off_s):
        stim_on |= (t2 >= a) & (t2 < b)
    volts[:, C2_CHANNELS.index("stim")] = np.where(stim_on, spec.stim_high_v, 0.0)
    low = np.mod(theta - SWITCH_ANGLE_DEG, 360.0) < SWITCH_LOW_WIDTH_DEG
    if spec.drop_switch_edges:
        pulse = np.cumsum(low & ~np.r_[False, low[:-1]]) - 1
        low &= ~np.isin(pulse, np.asarray(spec.drop_switch_edges))
    volts[:, C2_CHANNELS.index("switch")] = np.where(low, 0.02, spec.switch_high_v)
    arrays.update(stim_on=stim_on, switch_low=low)


def c2_noise(spec: TrialSpec, clean_volts: np.ndarray, t_c2_s: np.ndarray,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Noise on Computer 2's channels: filtered white noise, 50 Hz hum through the 25 Hz filter,
    the odd spike. Returns the noisy volts and their 12-bit counts."""
    volts = clean_volts.copy()
    n2 = volts.shape[0]
    analog = [C2_CHANNELS.index(c) for c in ("shear_r", "normal_r", "shear_l", "normal_l")]
    pots = [C2_CHANNELS.index(c) for c in ("pedal_r", "pedal_l")]
    noise = signal.lfilter(_B25, _A25, rng.normal(0.0, 1.0, (n2 + 200, len(analog))), axis=0)[200:]
    volts[:, analog] += noise * (spec.force_noise_v / _NOISE_GAIN)
    volts[:, pots] += rng.normal(0.0, spec.pot_noise_v, (n2, len(pots)))
    if spec.hum_amplitude_v > 0:
        phases = rng.uniform(0.0, 2 * math.pi, 6)
        for j, c in enumerate(analog + pots):
            volts[:, c] += spec.hum_amplitude_v * np.sin(2 * math.pi * 50.0 * t_c2_s + phases[j])
    for c in (C2_CHANNELS.index("stim"), C2_CHANNELS.index("switch")):
        volts[:, c] += rng.normal(0.0, spec.digital_noise_v, n2)
    for _ in range(spec.n_spikes):
        volts[int(rng.integers(0, n2)), analog[int(rng.integers(0, 4))]] += rng.choice([-1, 1]) * rng.uniform(1.0, 3.0)
    return volts, volts_to_counts(volts)
