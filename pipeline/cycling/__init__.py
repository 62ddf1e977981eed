"""FES-cycling stage (seed 003 §4.4.4): synchronisation, resampling, pedal forces, torque, power.

The synchronisation goes beyond the thesis (:mod:`.sync`). Per session (subject × cycling
session), :func:`.stage.analyse_session` takes each trial through these steps; each returns a
frozen result (:mod:`.results`), and the trial's :class:`~.results.TrialState` holds one per step:

1. :mod:`.alignment`: :func:`~.alignment.load_trial` → :class:`~.results.LoadedTrial`: Computer
   1's calibrated crank angle made cumulative, velocity, dropped packets and stalls
   (:func:`.sync.prepare_c1`) and Computer 2's channels. :func:`~.alignment.find_alignments` →
   :class:`~.results.TrialAlignments`: the switch-angle crossings, Computer 2's switch edges,
   every whole-revolution alignment and the one the stimulation flag singles out.
2. :mod:`.alignment`: :func:`~.alignment.synchronise_session` → :class:`~.results.TrialSync` per
   trial and the ``cycling_sessions`` row: the remaining trials resolved by the session or the
   overlap (:func:`~.alignment.resolve_revolutions`), the drift (ppm ± SE) from the trend of the
   offsets and each trial's final offset (:func:`~.alignment.fit_session_clock`).
3. :mod:`.signals`: :func:`~.signals.merge_signals` → :class:`~.results.MergedSignals`: cubic
   splines of Computer 1's angle and velocity against its time, evaluated at Computer 2's
   corrected sample times (§4.4.4); per side (:class:`~.results.SideSignals`) the pedal angle
   (gap found and filled, hum notched: :mod:`.pedal`), forces (spikes removed, mains notched,
   zero-lag Butterworth low-pass ``filter.*``: :func:`~.signals.filter_force`), Fx, Fy
   (Eq. 4.4.4.1–2) and gross crank torque (Eq. 4.2.3.9).
4. :mod:`.passive`: :func:`~.passive.choose_passive` → :class:`~.results.PassiveChoice`: the
   passive profile (:func:`~.passive.passive_profile`) of a whole passive trial or of the trial's
   last revolution (:func:`~.passive.last_revolution_mask`).
5. :mod:`.analysis`: :func:`~.analysis.analyse_trial` → :class:`~.results.TrialAnalysis`: net
   forces and torque (:func:`~.analysis.net_signals`), instantaneous and mean power over six
   complete revolutions (:func:`~.analysis.power_window`), crank speed and firing angles
   (:func:`~.analysis.firing_angles`), and the trial's profile.

The steps take the numbers they need as keyword arguments; :func:`.stage.run`,
:func:`.stage.analyse_session` and the per-trial adapters (:func:`~.alignment.start_trial`,
:func:`~.signals.merge_trial`) read them from the study's settings (``cycling.*``, ``filter.*``,
``qa.*``).

The other modules: :mod:`.sync` (the two computers' clocks), :mod:`.pedal` (pedal angle),
:mod:`.kinetics` (forces, torque, power, firing angles), :mod:`.sweeps` (firing-angle sweeps),
:mod:`.stage` (the session step, the stage's tables and ``run``), :mod:`.report` (its report
section), :mod:`.commands` (``nmes residuals``, ``nmes inspect``).
"""

from ..registry import Stage, register
from . import commands, report, stage

__all__ = ["STAGE"]

STAGE = register(Stage(
    name="cycling", run=stage.run, requires=("inventory",), provides=stage.TABLES,
    settings=("cycling", "filter", "qa"), report=(report.cycling_section,),
    key_results=(report.key_results,),
    commands=(commands.residuals,),
    summary="FES cycling: clock sync, pedal forces, crank torque, power, firing angles"))
