"""Biodex knee-extension sessions of the study simulator: isometric, isokinetic and fatigue.

Each subject has three sessions (raw-formats §4): ``isometric`` (knee angles 15–90°, seed 003
§4.3.4, Table 4.3.4.1), ``isokinetic`` (10–240 °/s, Table 4.3.4.2; seed 000 §3) and ``fatigue``
(5 min of 2 s on / 2 s off at 60°, sampled at 0–5 min; 003 §4.3.4). Every trial is an ADS export
(raw-formats §2) with channels ``torque current voltage angle``; every session has a calibration
CSV (raw-formats §3; 003 §4.3.3).

Generative model (all angles are anatomical knee FLEXION in degrees, 0 = straight knee; all torques
are knee EXTENSION positive, N·m; the extension velocity is ``-dθ/dt`` in °/s)::

    torque(t) = W(θ) + P(θ, ω) + I·θ̈ + M(t)          (the recorded torque, noise-free)

* ``W(θ) = a + b·cos θ``: weight of leg and Biodex arm (003 Eq. 4.3.7.1). The shank hangs at
  θ = 90°, so the leg pulls into flexion with a moment ``m g r cos θ``: ``b < 0``. The torque
  channel is tared with the unloaded arm horizontal (003 §4.3.3, weights hung from the arm), so
  the arm's own moment appears as ``a = +m_arm g r_arm`` and in ``b`` with the leg's.
* ``P(θ, ω)``: passive joint resistance — exponential end-range elastic terms (posterior
  structures resisting extension near 0°, quadriceps stretch near 90°+), a viscous term
  ``-(c1 ω + c3 ω³)`` that stays small up to 120 °/s and is marked at 240 °/s (seed 000 §4,
  Fig. 2), and a small Coulomb-like term ``-f tanh(ω/ω_f)`` that opens the hysteresis loop seen
  at 10 °/s (003 §4.3.7, Fig. 4.3.7.1).
* ``I·θ̈``: inertia of leg and arm during the dynamometer's acceleration/deceleration ramps at
  each end of range (003 §4.3.7: "inertial forces during the deceleration produced obvious
  deviations"). The sign follows from the leg's equation of motion with the arm's reaction.
* ``M(t) = activation(t) · muscle capacity``: the stimulated quadriceps (:func:`muscle_torque_nm`,
  replaceable): first-order activation with separate rise and fall delays (003 Eq. 4.2.2.4,
  a_min = 0), times a torque–angle parabola peaking at 45–60° (seed 000 §4, Fig. 3), Hill's
  torque–velocity hyperbola with a = 0.35 (seed 000 Eq. 6 and Appendix A; 35 % at 240 °/s,
  Fig. 5), recruitment linear above a threshold current (003 §4.3.4: threshold 35 mA, strong at
  90 mA), and fatigue driven by stimulation time with recovery in rest.

The stimulator monitor (`current`, `voltage`) is the sample-and-hold output of Figure 4.3.6.1:
35 Hz pulses (003 §4.3.1); at each pulse it rises to the pulse amplitude and droops until the next;
one pulse period after the last pulse it is released to 0. Stimulation on = first sample above
5 mA, off = the last rise (003 Table 4.3.6.1).

Every quantity in the truth tables is computed from the noise-free arrays with the definitions
of 003 Table 4.3.6.1 and §4.3.7 (see :func:`isometric_timing_parameters` and
:func:`reference_angle_parameters`); ``docs/simulator_biodex.md`` lists every parameter and column.

Modules: :mod:`.constants` (the protocol's numbers); :mod:`.leg` (the subject's constants and
the passive torques W, P, I·θ̈); :mod:`.torque_generator` (activation and the parametric
quadriceps) and :mod:`.model_torque` (the bundled muscle model as the default generator);
:mod:`.fatigue`; :mod:`.motion` (the dynamometer's isokinetic path); :mod:`.stimulation` (trains
and the monitor); :mod:`.trial` (a trial's plan and noise-free signals); :mod:`.truth` (Table
4.3.6.1 and §4.3.7 on the noise-free arrays); :mod:`.measurement` (calibration, day conditions,
noise and A/D counts); :mod:`.plans` (the sessions' trial order, currents and fatigue);
:mod:`.subject` (one subject written to disk: :func:`simulate_subject`, the entry point).
"""

from __future__ import annotations

from . import (constants, fatigue, leg, measurement, model_torque, motion, plans, stimulation,
               subject, torque_generator, trial, truth)
from .constants import *  # noqa: F403
from .fatigue import *  # noqa: F403
from .leg import *  # noqa: F403
from .measurement import *  # noqa: F403
from .model_torque import *  # noqa: F403
from .motion import *  # noqa: F403
from .plans import *  # noqa: F403
from .stimulation import *  # noqa: F403
from .subject import *  # noqa: F403
from .torque_generator import *  # noqa: F403
from .trial import *  # noqa: F403
from .truth import *  # noqa: F403

# each module lists its public names once, in its __all__; the package re-exports them all
__all__ = [*constants.__all__, *fatigue.__all__, *leg.__all__, *measurement.__all__,
           *model_torque.__all__, *motion.__all__, *plans.__all__, *stimulation.__all__,
           *subject.__all__, *torque_generator.__all__, *trial.__all__, *truth.__all__]
