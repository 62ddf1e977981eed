"""Constants of the simulated cycling sessions: channels, rates, the MOTOmed's counts, packets."""

from __future__ import annotations

from ..common import Transducer

__all__ = ["SESSIONS", "MUSCLES", "STIM_COLUMNS", "C2_CHANNELS", "C2_RATE_HZ", "NOMINAL_RPM", "G",
           "CRANK_COUNTS_PER_REV", "CRANK_DEG_PER_COUNT", "VELOCITY_TRANSDUCER",
           "MOTOR_CURRENT_TRANSDUCER", "SWITCH_ANGLE_DEG", "SWITCH_LOW_WIDTH_DEG", "POT_GAP_DEG",
           "STIM_PULSE_HZ", "PACKET_MEAN_MS", "PACKET_SD_MS", "PACKET_MIN_MS", "PACKET_MAX_MS",
           "PROFILE_BIN_DEG", "N_POWER_REVOLUTIONS"]


SESSIONS = ("cycling1", "cycling2", "cycling3")
MUSCLES = ("quadriceps", "hamstrings", "gluteals")
STIM_COLUMNS = {"quadriceps": "stim_q", "hamstrings": "stim_h", "gluteals": "stim_g"}
C2_CHANNELS = ["shear_r", "normal_r", "pedal_r", "shear_l", "normal_l", "pedal_l", "stim", "switch"]
C2_RATE_HZ = 250.0
NOMINAL_RPM = 50.0
G = 9.81


#: MOTOmed digital stream: 2160 crank counts per revolution (1/6° per count, count 0 at TDC), so
#: that the raw-formats §6 example (812 → 841 counts in 16.1 ms) is 50 rpm.
CRANK_COUNTS_PER_REV = 2160
CRANK_DEG_PER_COUNT = 360.0 / CRANK_COUNTS_PER_REV
VELOCITY_TRANSDUCER = Transducer(slope=0.125, intercept=-1.125)   # rpm per count; 409 ↔ 50 rpm
MOTOR_CURRENT_TRANSDUCER = Transducer(slope=0.01, intercept=-2.0)  # A per count; 377 ↔ 1.77 A


SWITCH_ANGLE_DEG = 320.0      # raw-formats §2: falling edge at 320°
SWITCH_LOW_WIDTH_DEG = 30.0   # "returning high some 30° later"
POT_GAP_DEG = 10.0            # potentiometer dead band (003 §4.4.4)
STIM_PULSE_HZ = 35.0          # 003 §4.4.1; only sets the ±8.5° uncertainty, pulses not modelled


#: Packet-interval model of Computer 1 (003 §4.4.1: ~16 ms, "generally less than 26 ms").
PACKET_MEAN_MS, PACKET_SD_MS, PACKET_MIN_MS, PACKET_MAX_MS = 15.6, 2.6, 9.0, 26.0


PROFILE_BIN_DEG = 2.0
N_POWER_REVOLUTIONS = 6       # raw-formats §5 default; 003 §4.4.4 "six complete revolutions"
