"""Parameter sets of the bundled muscle model: frozen dataclasses with a JSON (dict) form.

Every number is a field with its source in the field's comment; :func:`dataclasses.replace`
changes one, and :func:`to_dict` / :func:`from_dict` give the ``--params FILE`` form (nested
dicts; keys left out of a file keep their defaults, unknown keys are an error).

Sources: seed 000 App. A (Eq. 2–6 and the constants table), 000 Table 1, 003 §4.2.1–4.2.3.
Where a seed leaves a number out, the value chosen and its source are given beside the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field, replace
from pathlib import Path

__all__ = [
    "MomentArmQuadratic", "HillParams", "SarcomereParams", "MTUParams", "ActivationParams",
    "QuadricepsParams", "CyclingMuscleParams", "CyclingParams", "to_dict", "from_dict",
    "load_params", "save_params", "KELLIS_BALTZOPOULOS", "default_quadriceps", "default_cycling",
]


@dataclass(frozen=True)
class MomentArmQuadratic:
    """Knee moment arm ``d = c0 + c1·θ + c2·θ²`` (m), seed 000 Eq. 1 / Eq. 2.

    θ is the knee angle in **radians with flexion negative** (000 App. A, Eq. 2): a knee flexed
    by φ rad has θ = −φ. With the Kellis & Baltzopoulos (1999) constants of Eq. 2 the arm is
    0.0347 m at full extension, peaks at 0.0411 m at 49.6° of flexion and is 0.0368 m at 90°:
    positive and largest in mid-range, as a patellar-tendon arm should be. (Reading θ as flexion
    positive instead would give an arm that falls to 0.0076 m at 90°, which no study in 000
    Fig. 4 shows, so that reading is rejected.)
    """

    c0_m: float = 0.0347
    c1_m_per_rad: float = -0.01469
    c2_m_per_rad2: float = -0.0084857


KELLIS_BALTZOPOULOS = MomentArmQuadratic()


@dataclass(frozen=True)
class HillParams:
    """Force–velocity constants (000 Eq. 6, 003 Eq. 4.2.2.1–4.2.2.3).

    ``a_rel``: Hill's a as a fraction of the muscle's maximum isometric force F0 (0.35,
    Pierrynowski & Morrison 1985). ``b_rel_per_s``: Hill's b in optimal fibre lengths per second
    (2.25). ``eccentric_asymptote``: the ratio of maximum eccentric to isometric force (1.25,
    003 Eq. 4.2.2.2). ``a_scales_with_length``: reading of "a = 0.35·F_fo" — False (default):
    F_fo is the muscle's strength F0, so a = 0.35·F0 and Eq. 6's ``aA`` scales it by activation
    only; True: a = 0.35·F0·fl(l_f), so v_max does not drop on the ascending/descending limbs.
    ``eccentric_linear_above``: the error trap of Eq. 4.2.2.3 ("never eventuated in a final
    solution") replaced by a linear continuation of Eq. 4.2.2.2 beyond this force ratio, so the
    ODE stays finite and monotone; ``None`` gives the bare equation (infinite at 1.25).
    """

    a_rel: float = 0.35
    b_rel_per_s: float = 2.25
    eccentric_asymptote: float = 1.25
    a_scales_with_length: bool = False
    eccentric_linear_above: float | None = 1.2


@dataclass(frozen=True)
class SarcomereParams:
    """The narrower, sarcomere-based force–length curve (000 §5.4, Fig. 6).

    000 builds it from Stephenson et al. (1989) with human filament lengths of Walker & Schrodt
    (1974); the formulae are in Sinclair (2001), which the seeds do not reproduce. This is a
    filament-overlap reconstruction (Gordon, Huxley & Julian 1966 geometry) in µm: thick
    filament 1.60, thin filament 1.27 (Walker & Schrodt 1974), Z-disc 0.10 (so the plateau
    starts at 2·1.27 + 0.10 = 2.64 µm, the optimum 000 App. A footnote a uses), bare zone 0.17.
    Force is 1 on the plateau [2.64, 2.81], falls linearly to 0 at 1.60 + 2·1.27 + 0.10 =
    4.24 µm, falls to ``force_at_thick_contact`` where the thick filaments meet the Z-discs
    (1.60 + 0.10 = 1.70 µm), and to 0 at ``zero_short_um`` (Stephenson et al.'s loss of force at
    short lengths, hence "less active force at shorter fibre lengths"). Fibre length is
    normalised by the 2.64 µm optimum.
    """

    thick_um: float = 1.60
    thin_um: float = 1.27
    z_disc_um: float = 0.10
    bare_zone_um: float = 0.17
    force_at_thick_contact: float = 0.50
    zero_short_um: float = 1.30


@dataclass(frozen=True)
class MTUParams:
    """One muscle–tendon unit (000 App. A constants table; 003 §4.2.2).

    Lengths in m, angles in rad. ``length_anatomical_m``: muscle–tendon length with hip and
    knee at 0° (000 App. A: from Hawkins & Hull 1990 scaled to a 0.39 m thigh; their regression
    coefficients are not in the seeds, see :func:`default_quadriceps`). Lengths away from it:
    ``+∫ knee arm dφ_knee`` (quadriceps lengthen with flexion; hamstrings shorten) and
    ``± hip_moment_arm_m · φ_hip`` (see ``hip_sign``). ``knee_sign``: +1 knee extensor, −1 knee
    flexor, 0 not crossing the knee. ``hip_sign``: +1 the unit lengthens with hip flexion (hip
    extensors: hamstrings, gluteals), −1 shortens (rectus femoris, a hip flexor), 0 none.
    ``knee_moment_arm_m``: constant knee arm for units other than the quadriceps (which use the
    model's quadratic, :class:`MomentArmQuadratic`). ``tendon_strain_at_f0``: 3.3 % (Zajac 1989).
    """

    name: str
    max_isometric_force_n: float
    optimal_fibre_length_m: float
    pennation_rad: float
    tendon_slack_length_m: float
    length_anatomical_m: float
    tendon_strain_at_f0: float = 0.033
    knee_sign: int = 1
    hip_sign: int = 0
    hip_moment_arm_m: float = 0.0
    knee_moment_arm_m: float | None = None


@dataclass(frozen=True)
class ActivationParams:
    """Activation dynamics with delays (003 Eq. 4.2.2.4, after Pandy et al. 1990).

    The thesis's constants are in its §6.1.8, not in the seeds. Defaults are typical of surface
    NMES of paralysed quadriceps: electromechanical delay ~60 ms at onset and ~50 ms at offset
    (Carroll et al. 1989 report tens of ms), rise time constant 90 ms, fall 150 ms (relaxation of
    paralysed, fatigable muscle is slower than contraction). ``a_min``: the resting floor of
    Eq. 4.2.2.4 (0.01; it also keeps Eq. 4.2.2.2 defined in an unstimulated muscle).
    """

    delay_on_s: float = 0.06
    tau_rise_s: float = 0.09
    delay_off_s: float = 0.05
    tau_fall_s: float = 0.15
    a_min: float = 0.01


def _vastus_default() -> MTUParams:
    return MTUParams(
        name="vastus",
        max_isometric_force_n=400.0 * 5.04 / 6.04,   # 000 App. A: F_v = 5.04·F_rf
        optimal_fibre_length_m=0.085161,            # 000 App. A (Wickiewicz 1983, 2.64 µm)
        pennation_rad=0.157,                        # 000 App. A (Pierrynowski 1995)
        tendon_slack_length_m=0.156,                # 000 Table 1, present study
        length_anatomical_m=0.2095,                 # see default_quadriceps
    )


def _rectus_default() -> MTUParams:
    return MTUParams(
        name="rectus_femoris",
        max_isometric_force_n=400.0 / 6.04,
        optimal_fibre_length_m=0.07452,
        pennation_rad=0.175,
        tendon_slack_length_m=0.351,
        length_anatomical_m=0.4645,
        hip_sign=-1,
        hip_moment_arm_m=0.041,   # RF hip-flexion arm ~4 cm (Visser et al. 1990; Delp et al. 1990)
    )


@dataclass(frozen=True)
class QuadricepsParams:
    """The two-unit quadriceps of seed 000 (vastus + rectus femoris) in the Biodex posture.

    ``force_length``: ``"delp"`` (Delp et al. 1990 natural cubic spline, default) or
    ``"sarcomere"`` (:class:`SarcomereParams`). ``hip_flexion_deg``: the Biodex seat back at 90°
    to the cushion (000 §3), which shortens the biarticular rectus femoris. ``activation``: the
    constant activation of 000 §2 (1.0).
    """

    vastus: MTUParams = field(default_factory=_vastus_default)
    rectus: MTUParams = field(default_factory=_rectus_default)
    moment_arm: MomentArmQuadratic = field(default_factory=MomentArmQuadratic)
    hill: HillParams = field(default_factory=HillParams)
    force_length: str = "delp"
    sarcomere: SarcomereParams = field(default_factory=SarcomereParams)
    hip_flexion_deg: float = 90.0
    activation: float = 1.0

    @property
    def mtus(self) -> tuple[MTUParams, MTUParams]:
        return (self.vastus, self.rectus)

    def with_strength(self, total_n: float, ratio: float = 5.04) -> "QuadricepsParams":
        """The same model with total quadriceps strength ``total_n`` split ``ratio``:1 (000 App. A)."""
        fv = total_n * ratio / (1.0 + ratio)
        return replace(self, vastus=replace(self.vastus, max_isometric_force_n=fv),
                       rectus=replace(self.rectus, max_isometric_force_n=total_n - fv))

    def with_slack_lengths(self, vastus_m: float, rectus_m: float) -> "QuadricepsParams":
        """The same model with new tendon slack lengths (the parameters of 000 §5.1)."""
        return replace(self, vastus=replace(self.vastus, tendon_slack_length_m=vastus_m),
                       rectus=replace(self.rectus, tendon_slack_length_m=rectus_m))

    @property
    def strength_n(self) -> float:
        return self.vastus.max_isometric_force_n + self.rectus.max_isometric_force_n


def default_quadriceps() -> QuadricepsParams:
    """The quadriceps with seed 000's constants (App. A table, Table 1 slack lengths, Eq. 2 arm).

    Anatomical muscle–tendon lengths (000 App. A cites Hawkins & Hull 1990 without numbers):
    chosen so that with the Table 1 slack lengths (0.156 m, 0.351 m) each unit's fibres are at
    optimum length under maximal isometric force at 52.5° of knee flexion in the Biodex posture
    (hip 90°), the middle of the 45–60° where every subject peaked (000 §4) — which is what 000
    §5.1's fit enforced. This gives 0.2095 m (0.537 thigh lengths of 0.39 m) for vastus and
    0.4645 m for rectus femoris; Delp et al.'s (1990) model has vastus intermedius 0.087 + 0.136
    ≈ 0.22 m and rectus femoris 0.084 + 0.346 ≈ 0.43 m near this posture, of the same size.
    Total strength 400 N puts the peak torque near 16 N·m, mid-way in 000 §4's 10.5–22.8 N·m.
    """
    return QuadricepsParams()


@dataclass(frozen=True)
class CyclingMuscleParams:
    """The cycling model's muscle groups (003 §4.2: one effective muscle per group).

    Quadriceps = the seed-000 vastus + rectus femoris (rectus also flexes the hip). Hamstrings:
    Delp et al. (1990) biceps femoris long head architecture (l_fo 0.109 m, tendon slack 0.341 m,
    pennation 0), knee-flexion arm 0.030 m constant over the range (Visser et al. 1990 found
    the biceps femoris arm constant with knee angle; Kellis & Baltzopoulos 1999 report ~3 cm),
    hip-extension arm 0.065 m (Németh & Ohlsén 1985, ~6–7 cm). Gluteals: Delp et al. (1990)
    gluteus maximus (l_fo 0.144 m, slack 0.13 m, pennation 5°), hip-extension arm 0.065 m
    (Németh & Ohlsén 1985). Their anatomical lengths put the fibres at optimum at hip 60° /
    knee 60° (hamstrings) and hip 60° (gluteals), mid-range of recumbent FES cycling; strengths
    are moment-equivalent to ~15–20 N·m like the quadriceps and are fitted per subject in use.
    """

    quadriceps: QuadricepsParams = field(default_factory=QuadricepsParams)
    hamstrings: MTUParams = field(default_factory=lambda: MTUParams(
        name="hamstrings", max_isometric_force_n=500.0, optimal_fibre_length_m=0.109,
        pennation_rad=0.0, tendon_slack_length_m=0.341,
        length_anatomical_m=0.341 * 1.033 + 0.109 + 0.030 * math.radians(60) - 0.065 * math.radians(60),
        knee_sign=-1, hip_sign=1, hip_moment_arm_m=0.065, knee_moment_arm_m=0.030))
    gluteals: MTUParams = field(default_factory=lambda: MTUParams(
        name="gluteals", max_isometric_force_n=300.0, optimal_fibre_length_m=0.144,
        pennation_rad=0.087, tendon_slack_length_m=0.13,
        length_anatomical_m=0.13 * 1.033 + 0.144 * math.cos(0.087) - 0.065 * math.radians(60),
        knee_sign=0, hip_sign=1, hip_moment_arm_m=0.065))
    activation: ActivationParams = field(default_factory=ActivationParams)


@dataclass(frozen=True)
class CyclingParams:
    """Posture and drive of the cycling model (003 §4.2.1 simplifying assumptions).

    ``rpm``: constant crank speed (50 rpm, 003 §4.4.3). ``trunk_recline_deg``: trunk leaning
    back from vertical, which sets hip flexion = 90° + thigh elevation − recline (20°, the
    project simulator's value). ``n_revolutions``: simulated; the first ``discard_revolutions``
    are the initial transient (003 §4.2.2) and are not averaged. ``bin_deg``: profile bins (2°,
    003 §4.4.4 "every even crank angle").
    """

    muscles: CyclingMuscleParams = field(default_factory=CyclingMuscleParams)
    rpm: float = 50.0
    trunk_recline_deg: float = 20.0
    n_revolutions: int = 6
    discard_revolutions: int = 1
    bin_deg: float = 2.0


def default_cycling() -> CyclingParams:
    """The cycling model with its default constants (see :class:`CyclingMuscleParams`)."""
    return CyclingParams()


# ---------------------------------------------------------------------------------------------
# dict / JSON form
# ---------------------------------------------------------------------------------------------

def to_dict(obj) -> dict:
    """A parameter dataclass as nested plain dicts (JSON-ready)."""
    return dataclasses.asdict(obj)


def from_dict(cls, data: dict | None):
    """Build ``cls`` from a (possibly partial) nested dict; missing keys keep the defaults.

    Unknown keys raise ``KeyError`` naming the key, so a typo in a ``--params`` file is caught.
    """
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise KeyError(f"unknown {cls.__name__} parameter(s): {', '.join(sorted(unknown))}")
    base = cls() if _has_defaults(cls) else None
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value, hint = data[f.name], hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            if base is not None:
                value = _merge(getattr(base, f.name), value)
            else:
                value = from_dict(hint, value)
        kwargs[f.name] = value
    return replace(base, **kwargs) if base is not None else cls(**kwargs)


def _merge(current, patch: dict):
    """``current`` (a dataclass) with the fields of ``patch`` replaced, recursively."""
    hints = typing.get_type_hints(type(current))
    names = {f.name for f in dataclasses.fields(current)}
    unknown = set(patch) - names
    if unknown:
        raise KeyError(f"unknown {type(current).__name__} parameter(s): {', '.join(sorted(unknown))}")
    kwargs = {}
    for key, value in patch.items():
        if dataclasses.is_dataclass(hints[key]) and isinstance(value, dict):
            value = _merge(getattr(current, key), value)
        kwargs[key] = value
    return replace(current, **kwargs)


def _has_defaults(cls) -> bool:
    return all(f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
               for f in dataclasses.fields(cls))


def save_params(obj, path: str | Path) -> None:
    """Write a parameter set as JSON."""
    Path(path).write_text(json.dumps(to_dict(obj), indent=2, sort_keys=True) + "\n")


def load_params(cls, path: str | Path):
    """Read a (partial) JSON parameter file into ``cls`` (e.g. :class:`QuadricepsParams`)."""
    return from_dict(cls, json.loads(Path(path).read_text()))
