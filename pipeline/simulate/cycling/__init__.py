"""FES-cycling sessions of the study simulator: two-computer recordings on a MOTOmed ergometer.

What is simulated (seed 003 §4.4.1–4.4.4; full description with every parameter in
``docs/simulator_cycling.md``):

* **Kinematics** (003 §4.2.1). Planar two-segment leg, hip fixed at ``(hip_x, hip_y)`` relative to
  the crank axle (x forward, y up), shank+foot braced as one segment hinged at the pedal axle, knee
  on the side that avoids hyperextension. Crank angle ``phi`` is measured from TDC in the direction
  of rotation, so the pedal is at ``l_c·(sin phi, cos phi)``. The left leg is the same leg at
  ``phi + 180°``.
* **Muscles** (003 §4.2.2). Two selectable generators (``muscle_model``):

  - ``"hill"`` (default; issue 5 item 7): the bundled muscle model of ``pipeline.muscle`` — Hill
    muscle–tendon units (quadriceps = vastus + rectus femoris, hamstrings, gluteals; literature
    architecture and moment arms, :class:`~pipeline.muscle.params.CyclingMuscleParams`) whose fibre
    ODE is integrated over each trial (:class:`HillTrial`) at the trial's true crank angles (with
    the crank's ripple), activation Eq. 4.2.2.4 from the trial's actual switching packets with the
    subject's delays and time constants. The group's ``strength_nm`` (drawn as before) scales the
    model's F0 so that the peak isometric moment in a reference posture equals it; fatigue scales
    strength. Exact for the truth: the truth is computed from the same :class:`HillTrial`.
  - ``"static"``: joint moment = strength · fatigue · activation(t) · force–length(joint angles),
    a Gaussian force–length factor with the quadriceps peaking at 45–60° knee flexion and
    10–23 N·m isometric strength (seed 000, Results, Fig. 3); no fibre/tendon dynamics.
* **Activation** (003 Eq. 4.2.2.4): first-order rise to 1 with ``tau_rise`` starting ``delay_on``
  after stimulation onset, first-order fall to ``a_min = 0`` with ``tau_fall`` starting
  ``delay_off`` after cessation. Solved in closed form between switching events.
* **Kinetics** (003 §4.2.3 with segment inertia neglected, as the thesis does for nett forces).
  Joint moments ``M`` (muscle + passive joint stiffness/damping + segment weight) give the force
  the foot exerts on the pedal by virtual work, ``J(q)^T F = Q`` with ``J = dP/dq`` the leg's
  Jacobian; the crank torque is then exactly Eq. 4.2.3.9 in the measured (down-positive)
  convention, ``tau = (Fx·cos phi + Fy_down·sin phi)·l_c`` (= ``Q·dq/dphi``). The sign was checked:
  at phi = 90° (pedal forward) a downward push gives positive (propulsive) torque. The force has a
  tangential part ``tau/l_c`` and a radial part set by the leg geometry.
* **Pedal transducers** (003 Eq. 4.4.4.1–4.4.4.2 inverted): ``shear = Fx cos p + Fy sin p``,
  ``normal = −Fx sin p + Fy cos p`` with ``p`` the absolute pedal angle (positive = inclined
  forward; the foot is braced to the shank so the pedal is always inclined backward, ``p < 0``).
  ``pedal_*`` potentiometer: pedal-to-crank angle ``beta = (p − phi) mod 360``, valid over
  [10°, 360°); for ``beta`` in [0°, 10°) the wiper returns from maximum to minimum and the value is
  garbage (003 §4.4.4).
* **Crank motion and the two clocks** (003 §4.4.1, raw-formats §6). Motor-driven 50 rpm with a
  twice-per-revolution ripple plus a once-per-revolution ripple driven by the muscle torque (its
  first crank-angle harmonic, lagging 90°: the speed rises after the torque peak). Computer 1
  receives packets at irregular ~16 ms intervals (gaps ≤ 26 ms, dropped packets, the odd
  100–200 ms stall) and switches stimulation at its own packet times. Computer 2 samples at 250 Hz
  on its own clock: ``t_c2 = ref_c2 + (t_c1 − ref_c1)·(1 + drift_ppm·1e−6)``.

Public building blocks: :class:`LegGeometry`, :func:`leg_kinematics`, :func:`joint_moments`,
:class:`HillTrial`, :func:`hill_steady_state_profile`, :func:`hill_unit_geometry`,
:func:`pedal_forces`, :func:`activation`, :func:`stimulation_flags`, :func:`c1_packet_times`,
:func:`true_crank_angle_deg`, :func:`true_crank_velocity_dps`, :func:`steady_state_power_w`,
:func:`best_onset_deg`, :func:`optimum_firing_angles`, :class:`TrialSpec` with
:func:`default_trial_spec` (explicit parameters for edge cases), :func:`simulate_trial`,
:func:`write_trial`, and the entry point :func:`simulate_subject`.

Truth tables (columns in ``docs/simulator_cycling.md`` §4): ``cycling_sessions``,
``cycling_trials``, ``cycling_bursts``, ``cycling_optimum``, ``cycling_profiles``,
``cycling_calibration``.

Modules: :mod:`.constants`; :mod:`.leg` (geometry and kinematics); :mod:`.muscles` (groups,
activation, passive joints, the switching rule) and :mod:`.kinetics` (generalised and pedal
forces); :mod:`.clocks` (crank motion, packets, the two clocks); :mod:`.hill` (the bundled muscle
model as generator); :mod:`.optimum` (steady-state power, optimum firing angles); :mod:`.spec` (a
trial's parameters and result); :mod:`.physics` (the legs' noise-free state), :mod:`.computers`
(what Computers 1 and 2 record) and :mod:`.truth` (a trial's truth), assembled by :mod:`.trial`;
:mod:`.calibration` (the days' transducers), :mod:`.protocol` (session plans, trial timing) and
:mod:`.subject` (one subject written to disk: :func:`simulate_subject`, the entry point).
"""

from __future__ import annotations

from . import (calibration, clocks, computers, constants, hill, kinetics, leg, muscles, optimum,
               physics, protocol, spec, subject, trial, truth)
from .calibration import *  # noqa: F403
from .clocks import *  # noqa: F403
from .computers import *  # noqa: F403
from .constants import *  # noqa: F403
from .hill import *  # noqa: F403
from .kinetics import *  # noqa: F403
from .leg import *  # noqa: F403
from .muscles import *  # noqa: F403
from .optimum import *  # noqa: F403
from .physics import *  # noqa: F403
from .protocol import *  # noqa: F403
from .spec import *  # noqa: F403
from .subject import *  # noqa: F403
from .trial import *  # noqa: F403
from .truth import *  # noqa: F403

# each module lists its public names once, in its __all__; the package re-exports them all
__all__ = [*calibration.__all__, *clocks.__all__, *computers.__all__, *constants.__all__,
           *hill.__all__, *kinetics.__all__, *leg.__all__, *muscles.__all__, *optimum.__all__,
           *physics.__all__, *protocol.__all__, *spec.__all__, *subject.__all__, *trial.__all__,
           *truth.__all__]
