"""Quadriceps Hill model (seed 000 App. A, 003 §4.2.2): two muscle–tendon units.

Isometric equilibrium and dynamic (isokinetic) contractions.

Chain of equations for one unit, given muscle–tendon length ``l_mt``, activation ``A`` and the
state, fibre length ``l_f`` (003 Fig. 4.2.2.2):

1. pennation ``α = arcsin(l_fo sin α0 / l_f)`` (000 Eq. 3, 003 Eq. 4.2.2.5);
2. belly ``l_b = l_f cos α`` (003 Eq. 4.2.2.7);
3. tendon ``l_t = max(l_mt − l_b, l_ts)`` (000 Eq. 4, 003 Eq. 4.2.2.8);
4. tendon force ``F_t = k_t (l_t − l_ts)``, ``k_t = F0 / (0.033 l_ts)`` (003 Eq. 4.2.2.9);
5. fibre force ``F_f = F_t / cos α`` (000 Eq. 5, 003 Eq. 4.2.2.10);
6. isometric force ``F_iso = F0·A·fl(l_f / l_fo)`` (003 Eq. 4.2.2.11);
7. fibre velocity ``l_f' = v(F_f, F_iso)`` (000 Eq. 6, 003 Eq. 4.2.2.1–4.2.2.2).

Knee torque (extension positive, N·m) = Σ F_t · d_k(knee angle) with the quadriceps moment arm
of 000 Eq. 2 (or a fitted Eq. 1). Muscle–tendon length = anatomical length + ∫ d_k dφ_knee
(000 App. A) − r_hip·φ_hip for the rectus femoris.

Solvers. Isometric: the equilibrium ``F_f = F_iso`` (``l_f' = 0``) solved directly, vectorised
over angles (:func:`isometric_equilibrium`; batches of up to :data:`_SCALAR_ROOT_MAX` units run
the same iteration on plain floats, the same numbers without numpy's per-call cost). Dynamic:
the fibre-length ODE for a whole batch of units at once (:func:`integrate_fibres`) — production
path LSODA (``scipy.integrate.odeint``, compiled, stiff-capable, diagonal Jacobian), its
right-hand side either vectorised numpy over the batch (:func:`velocity_kernel`) or, for
batches of up to :data:`SCALAR_MAX_UNITS` units, generated straight-line plain-Python code
(:func:`compile_scalar_rhs`), which for a few units costs a tenth of numpy's per-call overhead;
reference path ``solve_ivp(method="Radau", rtol=1e-10)``. Isokinetic contractions:
:func:`isokinetic_torque`. Many cycling trials at once: :func:`.cycling.crank_torque_profiles`.
"""

from __future__ import annotations

import functools
import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import pandas as pd
from .curves import DELP_TABLE_X, _delp_parts, _sarcomere_points, fibre_velocity, force_length
from .params import HillParams, MomentArmQuadratic, MTUParams, QuadricepsParams, SarcomereParams

__all__ = [
    "knee_moment_arm_m", "knee_moment_arm_integral_m", "mtu_lengths_m", "MTUBatch",
    "mtu_state", "isometric_equilibrium", "isometric_torque_nm", "isometric_curve",
    "integrate_fibres", "isokinetic_torque", "isokinetic_curve", "isokinetic_contraction",
    "compile_scalar_rhs", "SCALAR_MAX_UNITS", "velocity_kernel", "isokinetic_batch",
]


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------

def knee_moment_arm_m(knee_flexion_deg, arm: MomentArmQuadratic | None = None):
    """Quadriceps knee moment arm (m) at anatomical knee flexion (deg, flexion positive).

    000 Eq. 2 / Eq. 1 with θ = −flexion in rad (the paper's flexion-negative convention; see
    :class:`~pipeline.muscle.params.MomentArmQuadratic`).

    Parameters
    ----------
    knee_flexion_deg : array_like
        Anatomical knee flexion [deg], 0 at full extension, flexion positive.
    arm : MomentArmQuadratic, optional
        Coefficients of the quadratic [m, m/rad, m/rad²]; default Kellis & Baltzopoulos (000
        Eq. 2).

    Returns
    -------
    numpy.ndarray
        Moment arm [m]; the shape of ``knee_flexion_deg``.
    """
    arm = arm or MomentArmQuadratic()
    theta = -np.deg2rad(np.asarray(knee_flexion_deg, dtype=float))
    return arm.c0_m + arm.c1_m_per_rad * theta + arm.c2_m_per_rad2 * theta**2


def knee_moment_arm_integral_m(knee_flexion_deg, arm: MomentArmQuadratic | None = None):
    """∫₀^φ d_k dφ (m): the quadriceps' lengthening from full extension to flexion φ (deg).

    Parameters
    ----------
    knee_flexion_deg : array_like
        Anatomical knee flexion φ [deg], flexion positive.
    arm : MomentArmQuadratic, optional
        Coefficients of the moment-arm quadratic; default Kellis & Baltzopoulos (000 Eq. 2).

    Returns
    -------
    numpy.ndarray
        Muscle–tendon lengthening [m] (the integral over φ in rad); the shape of
        ``knee_flexion_deg``.
    """
    arm = arm or MomentArmQuadratic()
    phi = np.deg2rad(np.asarray(knee_flexion_deg, dtype=float))
    # d(φ) = c0 − c1 φ + c2 φ² in terms of flexion φ = −θ
    return arm.c0_m * phi - arm.c1_m_per_rad * phi**2 / 2.0 + arm.c2_m_per_rad2 * phi**3 / 3.0


def mtu_lengths_m(params: QuadricepsParams, knee_flexion_deg, hip_flexion_deg=None):
    """Muscle–tendon lengths (m) of (vastus, rectus femoris) at knee flexion (deg): shape (2, n).

    Anatomical length + :func:`knee_moment_arm_integral_m` ± the hip term (000 App. A).

    Parameters
    ----------
    params : QuadricepsParams
        The model.
    knee_flexion_deg : array_like
        Anatomical knee flexion [deg], flexion positive; shape (n,).
    hip_flexion_deg : float or array_like, optional
        Hip flexion [deg]; default ``params.hip_flexion_deg`` (the Biodex seat, 90°).

    Returns
    -------
    numpy.ndarray
        Muscle–tendon length [m], one row per unit (vastus, rectus femoris); shape (2, n).
    """
    hip = params.hip_flexion_deg if hip_flexion_deg is None else hip_flexion_deg
    dl = knee_moment_arm_integral_m(knee_flexion_deg, params.moment_arm)
    out = []
    for m in params.mtus:
        hip_term = m.hip_sign * m.hip_moment_arm_m * np.deg2rad(hip)
        out.append(m.length_anatomical_m + dl + hip_term)
    return np.array(out)


# ---------------------------------------------------------------------------------------------
# Batched unit arrays and the force chain
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MTUBatch:
    """Per-unit constants of a batch of muscle–tendon units as arrays (shape ``(n,)``).

    Build with :meth:`from_params`. ``fl_kind`` and ``sarcomere`` are shared by the batch;
    Hill constants may differ per unit (``a_rel``, ``b_rel``).

    Parameters
    ----------
    f0 : numpy.ndarray
        Maximum isometric force [N].
    l_fo : numpy.ndarray
        Optimal fibre length [m].
    alpha0 : numpy.ndarray
        Pennation angle at optimal fibre length [rad].
    l_ts : numpy.ndarray
        Tendon slack length [m].
    k_t : numpy.ndarray
        Tendon stiffness [N/m].
    thickness : numpy.ndarray
        Muscle thickness ``l_fo·sin α0`` [m] (constant, 003 Eq. 4.2.2.6).
    a_rel : numpy.ndarray
        Hill's a over F0 (dimensionless).
    b_rel : numpy.ndarray
        Hill's b in optimal fibre lengths per second [1/s].
    hill : HillParams
        The batch's shared Hill options (eccentric asymptote and continuation, whether a
        scales with length); its ``a_rel`` and ``b_rel_per_s`` are not used.
    fl_kind : {"delp", "sarcomere"}, default "delp"
        The force–length curve.
    sarcomere : SarcomereParams, optional
        Parameters of the sarcomere curve.
    """

    f0: np.ndarray
    l_fo: np.ndarray
    alpha0: np.ndarray
    l_ts: np.ndarray
    k_t: np.ndarray
    thickness: np.ndarray
    a_rel: np.ndarray
    b_rel: np.ndarray
    hill: HillParams
    fl_kind: str = "delp"
    sarcomere: SarcomereParams | None = None

    @classmethod
    def from_params(cls, mtus: Sequence[MTUParams], hill: HillParams | Sequence[HillParams],
                    fl_kind: str = "delp", sarcomere: SarcomereParams | None = None) -> "MTUBatch":
        """A batch from unit parameters and one Hill set (or one per unit).

        Parameters
        ----------
        mtus : sequence of MTUParams
            The units, in batch order.
        hill : HillParams or sequence of HillParams
            One Hill set for every unit, or one per unit; the first gives the batch's shared
            options.
        fl_kind : {"delp", "sarcomere"}, default "delp"
            The force–length curve.
        sarcomere : SarcomereParams, optional
            Parameters of the sarcomere curve.

        Returns
        -------
        MTUBatch
            Arrays of shape (len(mtus),), the tendon stiffness from each unit's strain at F0.
        """
        hills = [hill] * len(mtus) if isinstance(hill, HillParams) else list(hill)
        arr = lambda xs: np.array(xs, dtype=float)
        f0 = arr([m.max_isometric_force_n for m in mtus])
        l_fo = arr([m.optimal_fibre_length_m for m in mtus])
        alpha0 = arr([m.pennation_rad for m in mtus])
        l_ts = arr([m.tendon_slack_length_m for m in mtus])
        strain = arr([m.tendon_strain_at_f0 for m in mtus])
        return cls(f0=f0, l_fo=l_fo, alpha0=alpha0, l_ts=l_ts, k_t=f0 / (strain * l_ts),
                   thickness=l_fo * np.sin(alpha0), a_rel=arr([h.a_rel for h in hills]),
                   b_rel=arr([h.b_rel_per_s for h in hills]), hill=hills[0], fl_kind=fl_kind,
                   sarcomere=sarcomere)

    def take(self, index) -> "MTUBatch":
        """The batch repeated/reordered by ``index`` (e.g. ``np.tile``-style expansion).

        Parameters
        ----------
        index : array_like of int
            Unit indices into this batch, repeats allowed; shape (m,).

        Returns
        -------
        MTUBatch
            A batch of m units; the shared options unchanged.
        """
        pick = lambda x: x[index]
        return MTUBatch(pick(self.f0), pick(self.l_fo), pick(self.alpha0), pick(self.l_ts),
                        pick(self.k_t), pick(self.thickness), pick(self.a_rel), pick(self.b_rel),
                        self.hill, self.fl_kind, self.sarcomere)


def mtu_state(batch: MTUBatch, l_f, l_mt, activation) -> dict[str, np.ndarray]:
    """Every quantity of the force chain (module docstring, steps 1–7) at fibre length ``l_f``.

    Returns ``alpha, belly, tendon_length, tendon_force, fibre_force, f_iso, fl, velocity``.

    Parameters
    ----------
    batch : MTUBatch
        The units, n of them.
    l_f : array_like
        Fibre length [m]; shape (n,) or (k, n) (broadcast against the batch), floored just
        above the muscle thickness.
    l_mt : array_like
        Muscle–tendon length [m], same shape.
    activation : array_like
        Activation (dimensionless, 0 to 1), broadcastable to ``l_f``.

    Returns
    -------
    dict of str to numpy.ndarray
        ``alpha`` pennation [rad], ``belly`` belly length [m], ``tendon_length`` [m],
        ``tendon_force`` [N], ``fibre_force`` [N], ``f_iso`` isometric force [N], ``fl``
        force–length factor (dimensionless), ``velocity`` fibre velocity [m/s], lengthening
        positive; each the broadcast shape.
    """
    l_f = np.maximum(np.asarray(l_f, dtype=float), batch.thickness * (1.0 + 1e-9) + 1e-12)
    sin_a = batch.thickness / l_f
    cos_a = np.sqrt(1.0 - sin_a * sin_a)
    belly = l_f * cos_a
    l_t = np.maximum(l_mt - belly, batch.l_ts)
    f_t = batch.k_t * (l_t - batch.l_ts)
    f_f = f_t / cos_a
    fl = force_length(l_f / batch.l_fo, batch.fl_kind, batch.sarcomere)
    act = np.asarray(activation, dtype=float)
    f_iso = batch.f0 * act * fl
    hill = HillParams(a_rel=1.0, b_rel_per_s=1.0, eccentric_asymptote=batch.hill.eccentric_asymptote,
                      a_scales_with_length=batch.hill.a_scales_with_length,
                      eccentric_linear_above=batch.hill.eccentric_linear_above)
    # per-unit a and b enter through f0·a_rel and l_fo·b_rel
    v = fibre_velocity(f_f, f_iso, act * batch.a_rel, batch.f0, batch.l_fo * batch.b_rel, hill, fl=fl)
    return {"alpha": np.arcsin(sin_a), "belly": belly, "tendon_length": l_t, "tendon_force": f_t,
            "fibre_force": f_f, "f_iso": f_iso, "fl": fl, "velocity": v}


# ---------------------------------------------------------------------------------------------
# Isometric equilibrium
# ---------------------------------------------------------------------------------------------

def isometric_equilibrium(batch: MTUBatch, l_mt, activation, tol_m: float = 1e-12,
                          max_iter: int = 60) -> dict[str, np.ndarray]:
    """Fibre length where ``F_f = F_iso`` (l_f' = 0) for every unit, vectorised.

    Solved in belly length x = l_f cos α (then l_f = √(x² + thickness²)) by the Illinois
    false-position method on a bracket that always holds the root: at x_hi = l_mt − l_ts the
    tendon is slack (F_f = 0 ≤ F_iso); at x_lo = l_mt − l_ts(1 + ε0·A·max fl) the tendon force
    is at least the largest possible F_iso (F_f ≥ F_t ≥ F_iso). Returns :func:`mtu_state` at the
    root plus ``fibre_length``.

    Parameters
    ----------
    batch : MTUBatch
        The units, n of them.
    l_mt : array_like
        Muscle–tendon length [m]; shape (n,).
    activation : array_like
        Activation (dimensionless, 0 to 1); scalar or shape (n,).
    tol_m : float, default 1e-12
        Stop when no unit's belly-length step exceeds this [m].
    max_iter : int, default 60
        Most false-position iterations.

    Returns
    -------
    dict of str to numpy.ndarray
        :func:`mtu_state`'s quantities at the root and ``fibre_length`` [m]; each shape (n,).
    """
    l_mt = np.asarray(l_mt, dtype=float)
    act = np.broadcast_to(np.asarray(activation, dtype=float), l_mt.shape)
    l_f = _equilibrium_fibre(batch, l_mt, act, tol_m, max_iter)
    out = mtu_state(batch, l_f, l_mt, act)
    out["fibre_length"] = l_f
    return out


def _equilibrium_force(batch: MTUBatch, l_mt, activation) -> tuple[np.ndarray, np.ndarray]:
    """``(fibre_length, tendon_force)`` of :func:`isometric_equilibrium` (the same numbers).

    Without the rest of :func:`mtu_state`.
    """
    l_mt = np.asarray(l_mt, dtype=float)
    act = np.broadcast_to(np.asarray(activation, dtype=float), l_mt.shape)
    if _scalar_root(batch, l_mt, act):
        return _equilibrium_scalar(batch, l_mt, act, 1e-12, 60)
    l_f = _equilibrium_fibre(batch, l_mt, act, 1e-12, 60)
    lf = np.maximum(l_f, batch.thickness * (1.0 + 1e-9) + 1e-12)      # mtu_state's chain
    sin_a = batch.thickness / lf
    cos_a = np.sqrt(1.0 - sin_a * sin_a)
    l_t = np.maximum(l_mt - lf * cos_a, batch.l_ts)
    return l_f, batch.k_t * (l_t - batch.l_ts)


def _equilibrium_fibre(batch: MTUBatch, l_mt: np.ndarray, act: np.ndarray, tol_m: float,
                       max_iter: int) -> np.ndarray:
    """The fibre length of :func:`isometric_equilibrium` (its Illinois iteration)."""
    if _scalar_root(batch, l_mt, act):
        return _equilibrium_scalar(batch, l_mt, act, tol_m, max_iter)[0]
    strain = batch.f0 / (batch.k_t * batch.l_ts)
    fl_max = 1.0005
    x_hi = np.maximum(l_mt - batch.l_ts, 1e-6)
    x_lo = np.maximum(l_mt - batch.l_ts * (1.0 + strain * act * fl_max) - 1e-9, 1e-7)

    def g(x):
        l_f = np.sqrt(x * x + batch.thickness**2)
        cos_a = x / l_f
        f_t = batch.k_t * np.maximum(l_mt - x - batch.l_ts, 0.0)
        fl = force_length(l_f / batch.l_fo, batch.fl_kind, batch.sarcomere)
        return f_t / cos_a - batch.f0 * act * fl

    # Illinois form: b is the newest iterate, a the retained end of opposite sign.
    a, b = x_lo, x_hi
    fa, fb = g(a), g(b)
    for _ in range(max_iter):
        denom = fb - fa
        c = b - fb * (b - a) / np.where(denom == 0.0, 1.0, denom)
        fc = g(c)
        flip = fc * fb < 0.0
        a = np.where(flip, b, a)
        fa = np.where(flip, fb, 0.5 * fa)
        step = np.abs(c - b)
        b, fb = c, fc
        if step.max() < tol_m:
            break
    x = b
    return np.sqrt(x * x + batch.thickness**2)


#: batches up to this many units solve the equilibrium in plain Python (:func:`_illinois_scalar`):
#: for a few units numpy's per-call cost is most of the time
_SCALAR_ROOT_MAX = 48


def _scalar_root(batch: MTUBatch, l_mt: np.ndarray, act: np.ndarray) -> bool:
    """Whether :func:`_equilibrium_scalar` takes this batch (small, one value per unit, finite)."""
    return (l_mt.ndim == 1 and l_mt.size <= _SCALAR_ROOT_MAX and batch.fl_kind in ("delp", "sarcomere")
            and batch.f0.shape == l_mt.shape and bool(np.isfinite(l_mt).all())
            and bool(np.isfinite(act).all()))


def _equilibrium_scalar(batch: MTUBatch, l_mt: np.ndarray, act: np.ndarray, tol_m: float,
                        max_iter: int) -> tuple[np.ndarray, np.ndarray]:
    """``(fibre_length, tendon_force)`` at equilibrium on plain floats.

    The numbers of the numpy path (the same operations in the same order; ``np.maximum(a, b)``
    is ``a if a > b else b``).
    """
    x = _illinois_scalar(batch, l_mt.tolist(), act.tolist(), tol_m, max_iter)
    sqrt = math.sqrt
    h, l_ts, k_t = batch.thickness.tolist(), batch.l_ts.tolist(), batch.k_t.tolist()
    lm = l_mt.tolist()
    l_f, f_t = [], []
    for i, xi in enumerate(x):
        lf = sqrt(xi * xi + h[i] * h[i])
        l_f.append(lf)
        floor = h[i] * (1.0 + 1e-9) + 1e-12                  # mtu_state's chain
        lf = lf if lf > floor else floor
        sin_a = h[i] / lf
        lt = lm[i] - lf * sqrt(1.0 - sin_a * sin_a)
        lt = lt if lt > l_ts[i] else l_ts[i]
        f_t.append(k_t[i] * (lt - l_ts[i]))
    return np.array(l_f), np.array(f_t)


def _illinois_scalar(batch: MTUBatch, l_mt: list, act: list, tol_m: float, max_iter: int) -> list:
    """The belly length at equilibrium of every unit.

    :func:`isometric_equilibrium`'s Illinois iteration on plain floats, the same operations in
    the same order (IEEE arithmetic and a correctly rounded square root, so the same numbers),
    the units in lockstep with the same stopping rule. The force–length factor as
    ``curves._delp`` (Delp's natural cubic spline) or as ``numpy.interp`` evaluates the
    sarcomere curve (``curves.sarcomere_force_length``).
    """
    n = len(l_mt)
    f0, k_t, l_ts = batch.f0.tolist(), batch.k_t.tolist(), batch.l_ts.tolist()
    h2 = (batch.thickness * batch.thickness).tolist()
    l_fo = batch.l_fo.tolist()
    sqrt = math.sqrt
    f0act = [f0[i] * act[i] for i in range(n)]
    if batch.fl_kind == "delp":
        kx, c0, c1, c2, c3 = _delp_parts()["lists"]
        last = len(kx) - 2

        def fl(z):
            k = bisect_left(kx, z) - 1
            k = k if k > 0 else 0
            k = k if k < last else last
            t_ = z - kx[k]
            val = ((c0[k] * t_ + c1[k]) * t_ + c2[k]) * t_ + c3[k]
            return val * (1.0 if (z >= 0.401 and z <= 1.621 and val > 0.0) else 0.0)
    else:
        xp, fp = (a.tolist() for a in _sarcomere_points(batch.sarcomere or SarcomereParams()))
        top = len(xp) - 1

        def fl(z):                    # numpy.interp(z, xp, fp, left=0, right=0), finite z
            if z < xp[0] or z > xp[top]:
                return 0.0
            j = bisect_right(xp, z) - 1
            if j == top or xp[j] == z:
                return fp[j]
            return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (z - xp[j]) + fp[j]

    def g(i, x):
        l_f = sqrt(x * x + h2[i])
        cos_a = x / l_f
        st = l_mt[i] - x - l_ts[i]
        f_t = k_t[i] * (st if st > 0.0 else 0.0)
        return f_t / cos_a - f0act[i] * fl(l_f / l_fo[i])

    b, fb, a, fa = [], [], [], []
    for i in range(n):
        strain = f0[i] / (k_t[i] * l_ts[i])
        hi = l_mt[i] - l_ts[i]
        lo = l_mt[i] - l_ts[i] * (1.0 + strain * act[i] * 1.0005) - 1e-9
        b.append(hi if hi > 1e-6 else 1e-6)
        a.append(lo if lo > 1e-7 else 1e-7)
    fa = [g(i, a[i]) for i in range(n)]
    fb = [g(i, b[i]) for i in range(n)]
    units = [(i, h2[i], l_mt[i], l_ts[i], k_t[i], f0act[i], l_fo[i]) for i in range(n)]
    for _ in range(max_iter):
        big = 0.0
        for i, h2i, lmi, ltsi, kti, f0ai, lfoi in units:      # g(i, c) inlined
            bi, fbi = b[i], fb[i]
            denom = fbi - fa[i]
            c = bi - fbi * (bi - a[i]) / (1.0 if denom == 0.0 else denom)
            l_f = sqrt(c * c + h2i)
            st = lmi - c - ltsi
            fc = kti * (st if st > 0.0 else 0.0) / (c / l_f) - f0ai * fl(l_f / lfoi)
            if fc * fbi < 0.0:
                a[i], fa[i] = bi, fbi
            else:
                fa[i] = 0.5 * fa[i]
            step = abs(c - bi)
            if step > big:
                big = step
            b[i], fb[i] = c, fc
        if big < tol_m:
            break
    return b


def _quad_batch(params: QuadricepsParams) -> MTUBatch:
    return MTUBatch.from_params(params.mtus, params.hill, params.force_length, params.sarcomere)


@functools.lru_cache(maxsize=512)
def _quad_batch_at(params: QuadricepsParams, n: int) -> MTUBatch:
    """Both units repeated for n angles (vastus × n, then rectus × n).

    Cached, as the fits ask for the same model many times (the arrays are not to be written to).
    """
    return _quad_batch(params).take(np.repeat([0, 1], n))


def isometric_torque_nm(params: QuadricepsParams, knee_flexion_deg, activation=None):
    """Modelled isometric knee-extension torque (N·m) at knee angles (deg), vectorised.

    Parameters
    ----------
    params : QuadricepsParams
        The model.
    knee_flexion_deg : float or array_like
        Anatomical knee flexion [deg], flexion positive; shape (n,) or scalar.
    activation : float or array_like, optional
        Activation (dimensionless, 0 to 1); default ``params.activation``.

    Returns
    -------
    float or numpy.ndarray
        Knee-extension torque [N·m], the sum over both units of tendon force × moment arm;
        shape (n,), or a scalar for a scalar angle.
    """
    knee = np.atleast_1d(np.asarray(knee_flexion_deg, dtype=float))
    act = params.activation if activation is None else activation
    l_mt = mtu_lengths_m(params, knee)                       # (2, n)
    batch = _quad_batch_at(params, knee.size)
    _, f_t = _equilibrium_force(batch, l_mt.ravel(), act)
    arm = knee_moment_arm_m(knee, params.moment_arm)
    torque = (f_t.reshape(2, -1) * arm).sum(axis=0)
    return torque if np.ndim(knee_flexion_deg) else torque[0]


def isometric_curve(params: QuadricepsParams, knee_flexion_deg=(15, 30, 45, 60, 75, 90)) -> pd.DataFrame:
    """Isometric torque–angle table, with each unit's tendon force and normalised fibre length.

    ``knee_angle_deg, torque_nm, torque_rel`` (÷ max), at ``params.activation``.

    Parameters
    ----------
    params : QuadricepsParams
        The model.
    knee_flexion_deg : sequence of float, default (15, 30, 45, 60, 75, 90)
        Anatomical knee flexion [deg], flexion positive.

    Returns
    -------
    pandas.DataFrame
        One row per angle: ``knee_angle_deg`` [deg], ``torque_nm`` [N·m], ``torque_rel``
        (÷ the largest torque of the table), ``moment_arm_m`` [m], ``vastus_force_n`` and
        ``rectus_force_n`` (tendon forces) [N], ``vastus_fibre_length_norm`` and
        ``rectus_fibre_length_norm`` (÷ optimal fibre length).
    """
    knee = np.asarray(knee_flexion_deg, dtype=float)
    l_mt = mtu_lengths_m(params, knee)
    batch = _quad_batch(params).take(np.repeat([0, 1], knee.size))
    l_f, f_t = _equilibrium_force(batch, l_mt.ravel(), params.activation)
    f_t = f_t.reshape(2, -1)
    l_norm = (l_f / batch.l_fo).reshape(2, -1)
    torque = (f_t * knee_moment_arm_m(knee, params.moment_arm)).sum(axis=0)
    return pd.DataFrame({
        "knee_angle_deg": knee, "torque_nm": torque, "torque_rel": torque / torque.max(),
        "moment_arm_m": knee_moment_arm_m(knee, params.moment_arm),
        "vastus_force_n": f_t[0], "rectus_force_n": f_t[1],
        "vastus_fibre_length_norm": l_norm[0], "rectus_fibre_length_norm": l_norm[1],
    })


# ---------------------------------------------------------------------------------------------
# Dynamics
# ---------------------------------------------------------------------------------------------

def velocity_kernel(batch: MTUBatch) -> Callable:
    """A lean ``v(l_f, l_mt, activation)`` for the whole batch.

    The same equations as :func:`mtu_state` (and :func:`~pipeline.muscle.curves.fibre_velocity`),
    with the constants folded once and the lengthening branch evaluated only when some unit
    lengthens. This is the right-hand side of the production integrator; a test checks it
    against :func:`mtu_state`.

    Parameters
    ----------
    batch : MTUBatch
        The units, n of them.

    Returns
    -------
    callable
        ``v(l_f, l_mt, activation)``: fibre length [m] and muscle–tendon length [m], shape
        (n,) or (k, n), and activation (dimensionless) → fibre velocity [m/s], lengthening
        positive, the same shape.

    Raises
    ------
    ValueError
        If ``batch.fl_kind`` is not ``"delp"`` or ``"sarcomere"``.
    """
    if batch.fl_kind == "delp":
        # Dense uniform table (curves.DELP_TABLE_*, error < 2e-9) with index arithmetic: ~3×
        # cheaper per call than the spline's searchsorted + cubic, and LSODA takes the same
        # number of steps with either (measured), so the production kernel uses the table.
        tab_x0, tab_inv_h = DELP_TABLE_X[0], 1.0 / (DELP_TABLE_X[1] - DELP_TABLE_X[0])
        tab_y = np.append(_delp_parts()["table_y"], [0.0, 0.0])
        tab_dy = np.diff(tab_y)
        tab_last = float(DELP_TABLE_X.size)

        def fl_of(x):
            u = np.minimum(np.maximum((x - tab_x0) * tab_inv_h, 0.0), tab_last)
            i = u.astype(np.intp)
            return tab_y[i] + (u - i) * tab_dy[i]
    elif batch.fl_kind == "sarcomere":
        fl_x, fl_y = _sarcomere_points(batch.sarcomere or SarcomereParams())   # exact: linear

        def fl_of(x):
            return np.interp(x, fl_x, fl_y, left=0.0, right=0.0)
    else:
        raise ValueError(f"unknown force-length curve {batch.fl_kind!r}")

    h, l_fo, l_ts, k_t, f0 = batch.thickness, batch.l_fo, batch.l_ts, batch.k_t, batch.f0
    a0 = batch.a_rel * f0
    b = batch.b_rel * l_fo
    e = batch.hill.eccentric_asymptote
    r = batch.hill.eccentric_linear_above
    scale_a = batch.hill.a_scales_with_length
    inv_lfo = 1.0 / l_fo
    floor = 1e-9 * f0
    lf_min = h * (1.0 + 1e-9) + 1e-12

    def v(l_f, l_mt, act):
        l_f = np.maximum(l_f, lf_min)
        sin_a = h / l_f
        cos_a = np.sqrt(1.0 - sin_a * sin_a)
        f = k_t * np.maximum(l_mt - l_f * cos_a - l_ts, 0.0) / cos_a
        fl = fl_of(l_f * inv_lfo)
        p = np.maximum(f0 * act * fl, floor)
        a_act = a0 * act * fl if scale_a else a0 * act
        out = b * (f - p) / (a_act + f)
        ecc = f > p
        if ecc.any():
            c = b * (1.0 - e) * p / (a_act + p)
            if r is None:
                lv = c * (f - p) / (f - e * p)
            else:
                fe = np.minimum(f, r * p)
                lv = c * (fe - p) / (fe - e * p) + c * (1.0 - e) * p / (r * p - e * p) ** 2 * np.maximum(f - r * p, 0.0)
            out = np.where(ecc, lv, out)
        return out

    return v


#: Batches up to this many units use the generated scalar right-hand side when one is offered
#: (:func:`compile_scalar_rhs`); above it numpy's per-call overhead is amortised.
SCALAR_MAX_UNITS = 12

_UNIT_TEMPLATE = """
    lf = y{j}
    if lf < LFMIN{j}:
        lf = LFMIN{j}
    sa = H{j} / lf
    ca = sqrt(1.0 - sa * sa)
    st = lm{j} - lf * ca - LTS{j}
    f = KT{j} * st / ca if st > 0.0 else 0.0
    x = lf * ILFO{j}
{fl_code}
    p = F0{j} * a{j} * fl
    if p < PFL{j}:
        p = PFL{j}
    aa = AZ{j} * a{j}{a_fl}
    if f <= p:
        den = aa + f
        v{j} = B{j} * (f - p) / (den if den > DFL{j} else DFL{j})
    else:
        c = B{j} * OME * p / (aa + p)
{ecc_code}
"""

#: generated sources and their compiled code by structure (size, curve, Hill options,
#: expressions, bound names); the constants are bound per call as the function's defaults.
_RHS_CODE: dict[tuple, tuple] = {}

_FL_DELP = """    if x < 0.401 or x > 1.621:
        fl = 0.0
    else:
        k = bisect_right(KN, x) - 1
        k = 0 if k < 0 else (KL if k > KL else k)
        t_ = x - KN[k]
        fl = ((C0[k] * t_ + C1[k]) * t_ + C2[k]) * t_ + C3[k]
        if fl < 0.0:
            fl = 0.0"""

_FL_SARC = """    if x <= SX[0] or x >= SX[-1]:
        fl = 0.0
    else:
        k = bisect_right(SX, x) - 1
        fl = SY[k] + SS[k] * (x - SX[k])"""


def _scalar_rhs_source(n: int, fl_code: str, r, a_scales: bool, scaled: bool, prologue: str,
                       lmt_exprs, act_exprs, ns: dict) -> str:
    """The generated source of :func:`compile_scalar_rhs` (one block per unit)."""
    lines = ["def rhs(y, t):"]
    lines += ["    " + ln for ln in prologue.strip("\n").splitlines()] if prologue.strip() else []
    lines.append("    " + ", ".join(f"y{j}" for j in range(n)) + (", = y.tolist()" if n == 1 else " = y.tolist()"))
    for j in range(n):
        lines.append(f"    lm{j} = {lmt_exprs[j]}")
        lines.append(f"    a{j} = {act_exprs[j]}")
    if r is None:
        ecc = "        v{j} = c * (f - p) / (f - ECC * p)"
    else:
        ecc = ("        if f <= ELIN * p:\n"
               "            v{j} = c * (f - p) / (f - ECC * p)\n"
               "        else:\n"
               "            fr = ELIN * p\n"
               "            v{j} = c * (fr - p) / (fr - ECC * p) + c * OME * p / (fr - ECC * p) ** 2 * (f - fr)")
    a_fl = " * fl" if a_scales else ""
    for j in range(n):
        lines.append(_UNIT_TEMPLATE.format(j=j, fl_code=fl_code, a_fl=a_fl,
                                           ecc_code=ecc.replace("{j}", str(j))).rstrip("\n"))
        if scaled:
            lines.append(f"    v{j} *= TS{j}")
    lines.append("    return [" + ", ".join(f"v{j}" for j in range(n)) + "]")
    # every bound name becomes a keyword-only default: a local of rhs (LOAD_FAST), cheaper
    # than a global lookup; the values are still bound per call (the def runs in ns)
    names = sorted(k for k in ns if k.isidentifier() and not k.startswith("__"))
    lines[0] = "def rhs(y, t, *, " + ", ".join(f"{k}={k}" for k in names) + "):"
    return "\n".join(lines) + "\n"


def compile_scalar_rhs(batch: MTUBatch, prologue: str, lmt_exprs: Sequence[str],
                       act_exprs: Sequence[str], namespace: dict | None = None,
                       time_scale=None) -> Callable:
    """A right-hand side ``rhs(y, t) -> list`` for LSODA, generated as plain-Python source.

    Straight-line source, one block per unit (the equations of :func:`velocity_kernel`).

    The source depends only on the batch's structure (size, curve, Hill options, the given
    expressions); it is built and compiled once and cached, and each call binds the units'
    constants as the generated function's keyword-only defaults (locals, cheaper to read than
    globals; a parameter change costs no recompilation — fitting evaluates hundreds of
    parameter sets).

    For a handful of units numpy's per-call overhead (~20 small-array operations, ~100 µs) is
    most of the cost of a right-hand-side call; straight-line scalar ``math`` with no loops,
    lookups or tuple unpacking costs ~2 µs per unit. The Delp factor is the natural cubic spline
    itself (13 knots by :func:`bisect.bisect_right`), exact and C², where the numpy kernel's
    dense table is C⁰. ``prologue``: source run first (may use ``t``); ``lmt_exprs[j]`` /
    ``act_exprs[j]``: expressions for unit j's muscle–tendon length and activation, evaluated
    in ``namespace``. ``time_scale`` (n,): as in :func:`integrate_fibres` (``t`` is then the
    normalised time, unit j's real time is ``t * TS[j]``, and its velocity is scaled by
    ``TS[j]``). A test checks the result against :func:`mtu_state`.

    Parameters
    ----------
    batch : MTUBatch
        The units, n of them.
    prologue : str
        Python statements run first in ``rhs`` (may use ``t``); may be empty.
    lmt_exprs : sequence of str
        n expressions: unit j's muscle–tendon length [m] at time ``t``.
    act_exprs : sequence of str
        n expressions: unit j's activation (dimensionless) at time ``t``.
    namespace : dict, optional
        Names the expressions use, bound as the function's keyword-only defaults.
    time_scale : array_like, optional
        Per-unit time scale [s]; shape (n,). ``t`` is then normalised time, unit j's real time
        ``t * TS[j]``.

    Returns
    -------
    callable
        ``rhs(y, t) -> list of float``: fibre lengths ``y`` [m], shape (n,), at time ``t`` [s]
        (or normalised time) → fibre velocities [m/s] (or [m] per unit normalised time), the
        form :func:`scipy.integrate.odeint` calls; its generated source is ``rhs.source``.

    Raises
    ------
    ValueError
        If ``batch.fl_kind`` is not ``"delp"`` or ``"sarcomere"``.
    """
    n = batch.f0.size
    ns = {"sqrt": math.sqrt, "exp": math.exp, "bisect_right": bisect_right, **(namespace or {})}
    if batch.fl_kind == "delp":
        kx, c0, c1, c2, c3 = _delp_parts()["lists"]
        ns.update(KN=list(kx), KL=len(kx) - 2, C0=list(c0), C1=list(c1), C2=list(c2), C3=list(c3))
        fl_code = _FL_DELP
    elif batch.fl_kind == "sarcomere":
        sx, sy = _sarcomere_points(batch.sarcomere or SarcomereParams())
        ns.update(SX=sx.tolist(), SY=sy.tolist(), SS=(np.diff(sy) / np.diff(sx)).tolist())
        fl_code = _FL_SARC
    else:
        raise ValueError(f"unknown force-length curve {batch.fl_kind!r}")
    e = float(batch.hill.eccentric_asymptote)
    r = batch.hill.eccentric_linear_above
    ns.update(OME=1.0 - e, ECC=e, ELIN=None if r is None else float(r))
    ts = None if time_scale is None else [float(x) for x in time_scale]
    ns["TS"] = ts if ts is not None else [1.0] * n
    ns.update({f"TS{j}": ns["TS"][j] for j in range(n)})
    f0s, lfos, hs = batch.f0.tolist(), batch.l_fo.tolist(), batch.thickness.tolist()
    ltss, kts = batch.l_ts.tolist(), batch.k_t.tolist()
    azs, bs = (batch.a_rel * batch.f0).tolist(), (batch.b_rel * batch.l_fo).tolist()
    for j in range(n):
        f0, l_fo, h = f0s[j], lfos[j], hs[j]
        ns.update({f"LFMIN{j}": h * (1.0 + 1e-9) + 1e-12, f"H{j}": h, f"LTS{j}": ltss[j],
                   f"KT{j}": kts[j], f"ILFO{j}": 1.0 / l_fo, f"F0{j}": f0,
                   f"PFL{j}": 1e-9 * f0, f"AZ{j}": azs[j], f"B{j}": bs[j], f"DFL{j}": 1e-12 * f0})
    # the source depends only on the structure: built and compiled once per structure
    key = (n, batch.fl_kind, r is None, bool(batch.hill.a_scales_with_length), ts is None, prologue,
           tuple(lmt_exprs), tuple(act_exprs), tuple(sorted(ns)))
    cached = _RHS_CODE.get(key)
    if cached is None:
        code = _scalar_rhs_source(n, fl_code, r, batch.hill.a_scales_with_length, ts is not None,
                                  prologue, lmt_exprs, act_exprs, ns)
        if len(_RHS_CODE) > 256:
            _RHS_CODE.clear()
        cached = _RHS_CODE[key] = (code, compile(code, "<scalar_rhs>", "exec"))
    code, compiled = cached
    exec(compiled, ns)   # noqa: S102 - our own generated source; binds the constants as defaults
    rhs = ns["rhs"]
    rhs.source = code
    return rhs


def integrate_fibres(batch: MTUBatch, l_mt_fn: Callable, activation_fn: Callable, t_eval,
                     l_f0, method: str = "lsoda", rtol: float | None = None,
                     atol: float | None = None, max_step: float = 0.0, time_scale=None,
                     dt: float = 0.002, scalar=None) -> np.ndarray:
    """Integrate the fibre-length ODE of every unit of ``batch`` at once; shape (len(t_eval), n).

    ``l_mt_fn(t)`` and ``activation_fn(t)`` return arrays of shape (n,) (muscle–tendon length,
    m, and activation); ``t`` is a scalar, or an (n,) array of per-unit times when
    ``time_scale`` is given. ``l_f0``: initial fibre lengths (003 §4.2.2 starts at optimum and
    discards the transient; :func:`isometric_equilibrium` gives a start without one).
    ``time_scale`` (n,): integrate in normalised time s (``t_eval`` is then in s), unit i at
    real time ``s·time_scale[i]`` — e.g. every contraction of a batch reaching its reading angle
    at s = 1, so that no unit's kink (end of range) falls inside another's integration.

    Methods (all vectorised over the batch — one right-hand-side call evaluates every unit):

    * ``"lsoda"`` (production default): ``scipy.integrate.odeint`` — adaptive LSODA, switching
      between Adams and BDF, its time loop in compiled code; the Jacobian is declared diagonal
      (``ml=mu=0``: units are independent), so stiffness costs one extra evaluation per
      Jacobian. Defaults rtol=1e-6, atol=1e-9 m.
    * ``"rk4"``: classical fixed-step Runge–Kutta at step ``dt`` (s), for batches whose units
      have kinks at different times (an adaptive step would shrink for every unit's kink). Stable
      while |∂v/∂l_f|·dt < 2.8, which holds for active shortening (|∂v/∂l_f| ≲ 110 /s) but not
      for a nearly passive, lengthening unit: use LSODA for cycling.
    * ``"reference"``: ``solve_ivp(method="Radau")`` at rtol=1e-10, atol=1e-13 m — the
      tight-tolerance, stiff-capable reference every faster path is tested against.

    ``scalar``: ``(prologue, lmt_exprs, act_exprs, namespace)`` source expressions of the same
    ``l_mt`` and activation (see :func:`compile_scalar_rhs`). With LSODA and at most
    :data:`SCALAR_MAX_UNITS` units the right-hand side is then generated plain-Python code
    instead of the numpy kernel (same equations; ~10× cheaper per call for a few units).

    Parameters
    ----------
    batch : MTUBatch
        The units, n of them.
    l_mt_fn : callable
        ``l_mt_fn(t)`` → muscle–tendon length [m], shape (n,); ``t`` [s].
    activation_fn : callable
        ``activation_fn(t)`` → activation (dimensionless, 0 to 1), shape (n,) or scalar.
    t_eval : array_like
        Output times [s] (normalised time with ``time_scale``), increasing; the first is the
        start.
    l_f0 : array_like
        Fibre lengths at ``t_eval[0]`` [m]; shape (n,).
    method : {"lsoda", "rk4", "reference"}, default "lsoda"
        The solver (above).
    rtol : float, optional
        Relative tolerance; default 1e-6 (LSODA) or 1e-10 (reference). Not used by RK4.
    atol : float, optional
        Absolute tolerance [m]; default 1e-9 (LSODA) or 1e-13 (reference). Not used by RK4.
    max_step : float, default 0.0
        Largest step of the adaptive solvers [s] (or normalised time); 0: no limit.
    time_scale : array_like, optional
        Per-unit time scale [s]: unit i's real time is ``s·time_scale[i]``; shape (n,).
    dt : float, default 0.002
        RK4 step [s] (or normalised time); each output interval is split into whole steps no
        longer than this.
    scalar : tuple, optional
        ``(prologue, lmt_exprs, act_exprs, namespace)`` for :func:`compile_scalar_rhs`.

    Returns
    -------
    numpy.ndarray
        Fibre lengths [m] at ``t_eval``; shape (len(t_eval), n).

    Raises
    ------
    RuntimeError
        If the reference solver fails.
    ValueError
        If ``method`` is not one of the three.
    """
    from scipy import integrate
    t_eval = np.asarray(t_eval, dtype=float)
    y0 = np.asarray(l_f0, dtype=float)
    if method == "lsoda" and scalar is not None and y0.size <= SCALAR_MAX_UNITS:
        rhs = compile_scalar_rhs(batch, *scalar, time_scale=time_scale)
        return integrate.odeint(rhs, y0, t_eval, rtol=1e-6 if rtol is None else rtol,
                                atol=1e-9 if atol is None else atol, ml=0, mu=0, hmax=max_step,
                                mxstep=100000)
    vel = velocity_kernel(batch)
    if time_scale is None:
        def rhs(y, t):
            return vel(y, l_mt_fn(t), activation_fn(t))
    else:
        ts = np.asarray(time_scale, dtype=float)

        def rhs(y, s):
            t = s * ts
            return ts * vel(y, l_mt_fn(t), activation_fn(t))

    if method == "lsoda":
        return integrate.odeint(rhs, y0, t_eval, rtol=1e-6 if rtol is None else rtol,
                                atol=1e-9 if atol is None else atol, ml=0, mu=0, hmax=max_step,
                                mxstep=100000)
    if method == "rk4":
        out = np.empty((t_eval.size, y0.size))
        out[0] = y = y0.copy()
        for k in range(1, t_eval.size):
            t0, t1 = t_eval[k - 1], t_eval[k]
            n_sub = max(1, int(math.ceil((t1 - t0) / dt - 1e-9)))
            h = (t1 - t0) / n_sub
            t = t0
            for _ in range(n_sub):   # the batch is one array: a loop over steps, not units
                k1 = rhs(y, t)
                k2 = rhs(y + 0.5 * h * k1, t + 0.5 * h)
                k3 = rhs(y + 0.5 * h * k2, t + 0.5 * h)
                k4 = rhs(y + h * k3, t + h)
                y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                t += h
            out[k] = y
        return out
    if method == "reference":
        from scipy.sparse import identity
        sol = integrate.solve_ivp(lambda t, y: rhs(y, t), (t_eval[0], t_eval[-1]), y0,
                                  method="Radau", t_eval=t_eval,
                                  rtol=1e-10 if rtol is None else rtol,
                                  atol=1e-13 if atol is None else atol,
                                  jac_sparsity=identity(y0.size, format="csc"),
                                  max_step=np.inf if not max_step else max_step)
        if not sol.success:
            raise RuntimeError(f"reference solve failed: {sol.message}")
        return sol.y.T
    raise ValueError(f"unknown method {method!r} (use 'lsoda', 'rk4' or 'reference')")


def _isokinetic_setup(params_list, velocities_dps, start_deg, end_deg):
    """Unit batch (2 per contraction), knee-angle law and anatomical offsets for a batch."""
    n = len(velocities_dps)
    mtus, hills = [], []
    for p in params_list:
        mtus.extend(p.mtus)
        hills.extend([p.hill, p.hill])
    kinds = {p.force_length for p in params_list}
    if len(kinds) != 1:
        raise ValueError("a batch must share one force-length curve")
    batch = MTUBatch.from_params(mtus, hills, params_list[0].force_length, params_list[0].sarcomere)
    omega = np.repeat(np.abs(np.asarray(velocities_dps, dtype=float)), 2)
    start = np.repeat(np.broadcast_to(np.asarray(start_deg, dtype=float), (n,)), 2)
    end = np.repeat(np.broadcast_to(np.asarray(end_deg, dtype=float), (n,)), 2)
    base = np.array([m.length_anatomical_m + m.hip_sign * m.hip_moment_arm_m * math.radians(p.hip_flexion_deg)
                     for p in params_list for m in p.mtus])
    c0 = np.repeat([p.moment_arm.c0_m for p in params_list], 2)
    c1 = np.repeat([p.moment_arm.c1_m_per_rad for p in params_list], 2)
    c2 = np.repeat([p.moment_arm.c2_m_per_rad2 for p in params_list], 2)
    act = np.repeat([p.activation for p in params_list], 2)

    start_r, omega_r, end_r = np.deg2rad(start), np.deg2rad(omega), np.deg2rad(end)
    k1, k2 = -c1 / 2.0, c2 / 3.0

    def knee_deg(t):
        return np.maximum(start - omega * t, end)

    def l_mt(t):
        phi = np.maximum(start_r - omega_r * t, end_r)
        return base + phi * (c0 + phi * (k1 + phi * k2))

    def arm(knee):
        th = -np.deg2rad(knee)
        return c0 + c1 * th + c2 * th**2

    def scalar(offset_s=None):
        # the same l_mt(t) and activation as source for compile_scalar_rhs; unit j's real time
        # is t·TS[j] (time_scale) plus offset_s[j] (the hold phase of isokinetic_batch)
        off = np.zeros(start.size) if offset_s is None else np.asarray(offset_s, dtype=float)
        pro, lmt = [], []
        ns = {f"IA{j}": float(a) for j, a in enumerate(np.broadcast_to(act, start.shape))}
        for j in range(start.size):
            ns.update({f"QS{j}": float(start_r[j]), f"QW{j}": float(omega_r[j]), f"QO{j}": float(off[j]),
                       f"QE{j}": float(end_r[j]), f"QB{j}": float(base[j]), f"QC{j}": float(c0[j]),
                       f"QK{j}": float(k1[j]), f"QL{j}": float(k2[j])})
            pro += [f"q{j} = QS{j} - QW{j} * (t * TS{j} + QO{j})", f"if q{j} < QE{j}:", f"    q{j} = QE{j}"]
            lmt.append(f"QB{j} + q{j} * (QC{j} + q{j} * (QK{j} + q{j} * QL{j}))")
        return "\n".join(pro), lmt, [f"IA{j}" for j in range(start.size)], ns

    l_mt.scalar = scalar
    return batch, knee_deg, l_mt, act, arm


def _as_list(params, n):
    if isinstance(params, QuadricepsParams):
        return [params] * n
    params = list(params)
    if len(params) != n:
        raise ValueError("give one parameter set, or one per velocity")
    return params


def isokinetic_torque(params, velocities_dps, start_deg=90.0, read_deg=60.0, end_deg=0.0,
                      method: str = "lsoda", rtol=None, atol=None) -> np.ndarray:
    """Knee torque (N·m) as the knee passes ``read_deg`` in isokinetic extension, for a batch.

    Each contraction starts at ``start_deg`` with the fibres at isometric equilibrium under
    constant activation (the state after the ≥300 ms of stimulation before the knee moves that
    000 §3 requires), then extends at ``velocities_dps`` towards ``end_deg`` (003 §4.3.7 reads
    torque at 60°). ``params``: one :class:`QuadricepsParams` or one per velocity (a batch may mix
    strengths, slack lengths, moment arms and Hill constants; one force–length curve). All
    contractions of the batch are integrated in one call. A velocity of 0 gives the isometric
    torque at ``read_deg``.

    Parameters
    ----------
    params : QuadricepsParams or sequence of QuadricepsParams
        One model for every contraction, or one per velocity.
    velocities_dps : float or array_like
        Knee extension velocity of each contraction [deg/s] (its magnitude is used); shape (n,).
    start_deg : float or array_like, default 90.0
        Knee flexion at the start [deg]; scalar or shape (n,).
    read_deg : float, default 60.0
        Knee flexion at which the torque is read [deg].
    end_deg : float, default 0.0
        Knee flexion at the end of the range [deg].
    method : {"lsoda", "rk4", "reference"}, default "lsoda"
        Solver of :func:`integrate_fibres`.
    rtol, atol : float, optional
        Solver tolerances (``atol`` [m]); defaults as in :func:`integrate_fibres`.

    Returns
    -------
    numpy.ndarray
        Knee-extension torque at ``read_deg`` [N·m]; shape (n,).

    Raises
    ------
    ValueError
        If ``params`` is a sequence of the wrong length, the models mix force–length curves, or
        not ``start_deg > read_deg > end_deg`` for a moving contraction.
    """
    vel = np.atleast_1d(np.asarray(velocities_dps, dtype=float))
    plist = _as_list(params, vel.size)
    out = np.empty(vel.size)
    still = vel == 0
    for i in np.flatnonzero(still):
        out[i] = isometric_torque_nm(plist[i], read_deg)
    moving = np.flatnonzero(~still)
    if moving.size == 0:
        return out
    sub = [plist[i] for i in moving]
    start = np.broadcast_to(np.asarray(start_deg, dtype=float), vel.shape)[moving]
    batch, knee_deg, l_mt, act, arm = _isokinetic_setup(sub, vel[moving], start, end_deg)
    l_f0 = _equilibrium_force(batch, l_mt(0.0), act)[0]
    if read_deg <= end_deg or np.any(start <= read_deg):
        raise ValueError("need start_deg > read_deg > end_deg")
    t_read = (start - read_deg) / np.abs(vel[moving])
    t_units = np.repeat(t_read, 2)
    # normalised time: every contraction reaches read_deg at s = 1, before any end-of-range kink
    sol = integrate_fibres(batch, l_mt, lambda t: act, [0.0, 1.0], l_f0, method,
                           rtol, atol, time_scale=t_units,
                           scalar=l_mt.scalar() if t_units.size <= SCALAR_MAX_UNITS else None)
    st = mtu_state(batch, sol[-1], l_mt(t_units), act)
    torque = (st["tendon_force"] * arm(np.full(t_units.shape, float(read_deg)))).reshape(-1, 2).sum(axis=1)
    out[moving] = torque
    return out


def isokinetic_curve(params: QuadricepsParams, velocities_dps=(0, 10, 30, 60, 90, 120, 240),
                     start_deg=90.0, read_deg=60.0, method="lsoda") -> pd.DataFrame:
    """Torque–velocity table at ``read_deg``: ``velocity_dps, torque_nm, torque_rel`` (÷ isometric).

    Parameters
    ----------
    params : QuadricepsParams
        The model.
    velocities_dps : sequence of float, default (0, 10, 30, 60, 90, 120, 240)
        Knee extension velocities [deg/s]; 0 is isometric.
    start_deg, read_deg, method
        As for :func:`isokinetic_torque`.

    Returns
    -------
    pandas.DataFrame
        One row per velocity: ``velocity_dps`` [deg/s], ``torque_nm`` [N·m] and ``torque_rel``
        (÷ the isometric torque at ``read_deg``).
    """
    vel = np.asarray(velocities_dps, dtype=float)
    torque = isokinetic_torque(params, vel, start_deg, read_deg, method=method)
    iso = isometric_torque_nm(params, read_deg)
    return pd.DataFrame({"velocity_dps": vel, "torque_nm": torque, "torque_rel": torque / iso})


def isokinetic_contraction(params: QuadricepsParams, velocity_dps: float, start_deg=90.0,
                           end_deg=0.0, duration_s=1.0, sample_hz=1000.0, method="lsoda",
                           initial: str = "equilibrium", **solver) -> pd.DataFrame:
    """Time course of one isokinetic extension of both units (``duration_s`` at ``sample_hz``).

    ``initial="equilibrium"`` starts from isometric equilibrium at ``start_deg``; ``"optimal"``
    starts both fibres at optimum length as 003 §4.2.2 does (then discard the first ~0.1 s).
    Columns: ``time_s, knee_angle_deg, torque_nm``, per unit ``*_tendon_force_n``,
    ``*_fibre_length_m``, ``*_fibre_velocity_mps``.

    Parameters
    ----------
    params : QuadricepsParams
        The model.
    velocity_dps : float
        Knee extension velocity [deg/s] (its magnitude is used).
    start_deg : float, default 90.0
        Knee flexion at the start [deg].
    end_deg : float, default 0.0
        Knee flexion at the end of the range, held there after [deg].
    duration_s : float, default 1.0
        Length of the time course [s].
    sample_hz : float, default 1000.0
        Output sampling rate [Hz].
    method : {"lsoda", "rk4", "reference"}, default "lsoda"
        Solver of :func:`integrate_fibres`.
    initial : {"equilibrium", "optimal"}, default "equilibrium"
        Initial fibre lengths.
    **solver
        Further keyword arguments of :func:`integrate_fibres` (``rtol``, ``atol``,
        ``max_step``, ``dt``, ...).

    Returns
    -------
    pandas.DataFrame
        One row per sample: ``time_s`` [s], ``knee_angle_deg`` [deg], ``torque_nm`` [N·m], and
        per unit (by name: ``vastus``, ``rectus_femoris``) ``*_tendon_force_n`` [N],
        ``*_fibre_length_m`` [m], ``*_fibre_velocity_mps`` [m/s, lengthening positive].

    Raises
    ------
    ValueError
        If ``initial`` is neither ``"equilibrium"`` nor ``"optimal"``.
    """
    batch, knee_deg, l_mt, act, arm = _isokinetic_setup([params], [velocity_dps], [start_deg], end_deg)
    t = np.arange(0.0, duration_s + 0.5 / sample_hz, 1.0 / sample_hz)
    if initial == "equilibrium":
        l0 = _equilibrium_force(batch, l_mt(0.0), act)[0]
    elif initial == "optimal":
        l0 = batch.l_fo.copy()
    else:
        raise ValueError("initial must be 'equilibrium' or 'optimal'")
    sol = integrate_fibres(batch, l_mt, lambda tt: act, t, l0, method,
                           scalar=l_mt.scalar() if not solver.get("time_scale") else None, **solver)
    knee2 = knee_deg(t[:, None])                       # (n_t, 2), elementwise in t
    st = mtu_state(batch, sol, l_mt(t[:, None]), act)
    torque = (st["tendon_force"] * arm(knee2)).sum(axis=1)
    knee = knee2[:, 0]
    frame = {"time_s": t, "knee_angle_deg": knee, "torque_nm": torque}
    for j, m in enumerate(params.mtus):
        frame[f"{m.name}_tendon_force_n"] = st["tendon_force"][:, j]
        frame[f"{m.name}_fibre_length_m"] = sol[:, j]
        frame[f"{m.name}_fibre_velocity_mps"] = st["velocity"][:, j]
    return pd.DataFrame(frame)


def isokinetic_batch(params, velocities_dps, duration_s=1.0, start_deg=90.0, end_deg=0.0,
                     n_out: int = 51, method: str = "lsoda", rtol=None, atol=None) -> pd.DataFrame:
    """A batch of isokinetic contractions of both units, each ``duration_s`` long, in one solve.

    Contraction i extends from ``start_deg`` at ``velocities_dps[i]`` until it reaches
    ``end_deg`` at ``t_i = (start − end)/ω_i`` and is then held there (the Biodex stops at the end
    of its range) until ``duration_s``. Fibres start at isometric equilibrium. Time is normalised
    per contraction so that every contraction's end-of-range kink falls at s = 1 (movement
    s ∈ [0, 1], hold s ∈ [1, 2]); the two phases are solved as two calls for the whole batch, so
    the adaptive step never shrinks for one contraction's kink while integrating the others.
    ``params``: one :class:`QuadricepsParams` or one per contraction. Returns a long table:
    ``contraction, time_s, knee_angle_deg, torque_nm, vastus_force_n, rectus_force_n`` with
    ``n_out`` samples per phase (real times differ between contractions).

    Parameters
    ----------
    params : QuadricepsParams or sequence of QuadricepsParams
        One model for every contraction, or one per contraction.
    velocities_dps : float or array_like
        Knee extension velocity of each contraction [deg/s], non-zero (magnitude used);
        shape (n,).
    duration_s : float, default 1.0
        Length of every contraction, movement plus hold [s].
    start_deg : float or array_like, default 90.0
        Knee flexion where each contraction starts [deg]; scalar or shape (n,).
    end_deg : float, default 0.0
        Knee flexion where the movement stops and is held [deg].
    n_out : int, default 51
        Output samples per phase, evenly spaced in normalised time.
    method, rtol, atol
        As for :func:`isokinetic_torque`.

    Returns
    -------
    pandas.DataFrame
        Sorted by ``contraction`` (index into ``velocities_dps``) then ``time_s`` [s]:
        ``knee_angle_deg`` [deg], ``torque_nm`` [N·m], ``vastus_force_n`` and
        ``rectus_force_n`` (tendon forces) [N].

    Raises
    ------
    ValueError
        If a velocity is 0, ``params`` is a sequence of the wrong length, or the models mix
        force–length curves.
    """
    vel = np.abs(np.atleast_1d(np.asarray(velocities_dps, dtype=float)))
    if np.any(vel <= 0):
        raise ValueError("velocities must be non-zero (use isometric_torque_nm for 0)")
    plist = _as_list(params, vel.size)
    start = np.broadcast_to(np.asarray(start_deg, dtype=float), vel.shape)
    batch, knee_deg, l_mt, act, arm = _isokinetic_setup(plist, vel, start, end_deg)
    y0 = _equilibrium_force(batch, l_mt(0.0), act)[0]
    t_move = np.minimum((start - end_deg) / vel, duration_s)
    t_hold = duration_s - t_move
    s = np.linspace(0.0, 1.0, n_out)
    tm = np.repeat(t_move, 2)
    th = np.repeat(t_hold, 2)
    move = integrate_fibres(batch, l_mt, lambda t: act, s, y0, method, rtol, atol, time_scale=tm,
                            scalar=l_mt.scalar() if tm.size <= SCALAR_MAX_UNITS else None)
    hold_needed = np.any(th > 0)
    if hold_needed:
        # hold phase: t = t_move + (s' ) * t_hold, s' in [0, 1]; a unit with no hold stays put
        def l_mt_hold(t):
            return l_mt(tm + t)
        hold = integrate_fibres(batch, l_mt_hold, lambda t: act, s, move[-1], method, rtol, atol,
                                time_scale=th,
                                scalar=l_mt.scalar(tm) if tm.size <= SCALAR_MAX_UNITS else None)
    sols, times = [move], [s[:, None] * tm]
    if hold_needed:
        sols.append(hold[1:])
        times.append(tm + s[1:, None] * th)
    sol, t_all = np.concatenate(sols), np.concatenate(times)        # (n_t, 2n)
    st = mtu_state(batch, sol, l_mt(t_all), act)
    knee = knee_deg(t_all)
    f = st["tendon_force"]
    torque = (f * arm(knee)).reshape(len(t_all), -1, 2).sum(axis=2)
    n_t = len(t_all)
    frames = [pd.DataFrame({
        "contraction": np.tile(np.arange(vel.size), n_t), "time_s": t_all[:, 0::2].ravel(),
        "knee_angle_deg": knee[:, 0::2].ravel(), "torque_nm": torque.ravel(),
        "vastus_force_n": f[:, 0::2].ravel(), "rectus_force_n": f[:, 1::2].ravel()})]
    out = pd.concat(frames, ignore_index=True)
    return out.sort_values(["contraction", "time_s"], kind="stable").reset_index(drop=True)
