"""Constants of the simulated Biodex sessions (seed 003 §4.3, Table 4.3.6.1; seed 000 §3)."""

from __future__ import annotations

__all__ = ["SESSIONS", "CHANNELS", "ISOMETRIC_ANGLES_DEG", "ISOKINETIC_VELOCITIES_DPS",
           "SLOW_VELOCITIES_DPS", "REFERENCE_ANGLE_DEG", "REFERENCE_WINDOW_DEG", "PULSE_RATE_HZ",
           "PULSE_PERIOD_S", "CURRENT_THRESHOLD_MA", "TORQUE_ONSET_NM", "PLATEAU_WINDOW_S",
           "REST_WINDOW_S", "MIN_REST_SAMPLES", "STIM_OFF_HALF_WIDTH", "DUTY_ON_S", "DUTY_OFF_S",
           "FATIGUE_SAMPLE_MIN", "FILE_DURATION_S", "CURRENT_LIMIT_PCT", "GRAVITY",
           "POOR_CALIBRATION"]


SESSIONS = ("isometric", "isokinetic", "fatigue")
CHANNELS = ["torque", "current", "voltage", "angle"]
ISOMETRIC_ANGLES_DEG = (15, 30, 45, 60, 75, 90)          # 003 §4.3.4
ISOKINETIC_VELOCITIES_DPS = (10, 30, 60, 90, 120, 240)   # seed 000 §3 (003 Table 4.3.4.2: "250")
SLOW_VELOCITIES_DPS = (10, 30)                           # sampled at 200 Hz (003 §4.3.5)
REFERENCE_ANGLE_DEG = 60.0                               # 003 §4.3.7
REFERENCE_WINDOW_DEG = 0.5
PULSE_RATE_HZ = 35.0                                     # 003 §4.3.1
PULSE_PERIOD_S = 1.0 / PULSE_RATE_HZ
CURRENT_THRESHOLD_MA = 5.0                               # 003 Table 4.3.6.1
TORQUE_ONSET_NM = 0.1                                    # 003 Table 4.3.6.1
PLATEAU_WINDOW_S = (0.5, 1.5)                            # 003 Table 4.3.6.1
REST_WINDOW_S = 1.0
MIN_REST_SAMPLES = 300                                   # 003 Table 4.3.6.1, note 1
STIM_OFF_HALF_WIDTH = 5                                  # "five time periods before and after"
DUTY_ON_S, DUTY_OFF_S = 2.0, 2.0                         # 003 §4.3.4
FATIGUE_SAMPLE_MIN = (0, 1, 2, 3, 4, 5)
FILE_DURATION_S = 15.0                                   # 003 §4.3.5
CURRENT_LIMIT_PCT = 7.0                                  # 003 §4.3.6; seed 000 §3
GRAVITY = 9.81
#: (subject index, session) of the one deliberately poor torque calibration (R² < 0.999).
POOR_CALIBRATION = (1, "isokinetic")
