"""The component curves of the Hill model: force–length, force–velocity, tendon, pennation.

All functions take and return numpy arrays (broadcasting) and are pure.

* Force–length, Delp et al. (1990): the SIMM/OpenSim points through a natural cubic spline, as
  seed 002 §4.2.1 does (``scipy.interpolate.CubicSpline(bc_type="natural")``), zero outside
  [0.401, 1.621]. The spline dips to −3e-6 between the leading zeros; it is clipped at 0.
* Force–length, sarcomere-based (000 §5.4, Fig. 6): :func:`sarcomere_force_length`.
* Force–velocity: Hill/Stern in shortening (000 Eq. 6, 003 Eq. 4.2.2.1), Pierrynowski–Morrison
  in lengthening (003 Eq. 4.2.2.2) — :func:`fibre_velocity` and its inverse :func:`hill_force`.
* Tendon: linear, 3.3 % strain at F0 (000 App. A, Zajac 1989; 003 Eq. 4.2.2.8–4.2.2.9).
* Pennation at constant thickness (000 Eq. 3, 003 Eq. 4.2.2.5–4.2.2.6).
"""

from __future__ import annotations

import numpy as np

from .params import HillParams, SarcomereParams

__all__ = [
    "DELP_POINTS", "delp_force_length", "sarcomere_force_length", "force_length",
    "force_length_and_slope", "pennation_angle", "tendon_force", "tendon_stiffness",
    "fibre_velocity", "hill_force", "DELP_TABLE_X", "DELP_TABLE_Y", "delp_force_length_fast",
]

#: Delp et al. (1990) active force–length points (normalised fibre length, normalised force).
DELP_POINTS = np.array([
    (0.401, 0.0), (0.402, 0.0), (0.4035, 0.0), (0.52725, 0.226667), (0.62875, 0.636667),
    (0.71875, 0.856667), (0.86125, 0.95), (1.045, 0.993333), (1.2175, 0.77),
    (1.43875, 0.246667), (1.61875, 0.0), (1.62, 0.0), (1.621, 0.0),
])

#: the spline's pieces, built on first use (scipy.interpolate is imported then, not with this
#: module): see :func:`_delp_parts`
_DELP_PARTS: dict = {}


def _delp_parts() -> dict:
    """Delp's natural cubic spline and its parts, built once.

    ``scipy.interpolate.CubicSpline(bc_type="natural")``: ``spline``, knots ``x``, coefficients ``c`` (4, pieces; t³ … t⁰) and ``c0``…``c3``,
    ``last`` (index of the last piece), their ``lists`` (for plain-Python code) and the dense
    ``table_y`` at :data:`DELP_TABLE_X`.
    """
    if not _DELP_PARTS:
        from scipy.interpolate import CubicSpline
        spline = CubicSpline(DELP_POINTS[:, 0], DELP_POINTS[:, 1], bc_type="natural")
        x = np.ascontiguousarray(spline.x)
        c = np.ascontiguousarray(spline.c)
        cs = [np.ascontiguousarray(c[k]) for k in range(4)]
        _DELP_PARTS.update(spline=spline, x=x, c=c, c0=cs[0], c1=cs[1], c2=cs[2], c3=cs[3],
                           last=x.size - 2, lists=tuple(a.tolist() for a in (x, *cs)),
                           table_y=np.ascontiguousarray(np.maximum(spline(DELP_TABLE_X), 0.0)))
    return _DELP_PARTS


#: module attributes computed on first access (PEP 562): the spline object and its dense table
_LAZY = {"_DELP": "spline", "_DELP_X": "x", "_DELP_C": "c", "_DELP_C0": "c0", "_DELP_C1": "c1",
         "_DELP_C2": "c2", "_DELP_C3": "c3", "_DELP_LAST": "last", "DELP_TABLE_Y": "table_y"}


def __getattr__(name):
    if name in _LAZY:
        return _delp_parts()[_LAZY[name]]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _delp(x, slope: bool = True):
    """Delp spline value (and slope) with one searchsorted (faster than CubicSpline.__call__)."""
    d = _DELP_PARTS or _delp_parts()
    x = np.asarray(x, dtype=float)
    i = np.minimum(np.maximum(np.searchsorted(d["x"], x) - 1, 0), d["last"])
    t = x - d["x"][i]
    c0, c1, c2 = d["c0"][i], d["c1"][i], d["c2"][i]
    val = ((c0 * t + c1) * t + c2) * t + d["c3"][i]
    inside = (x >= 0.401) & (x <= 1.621) & (val > 0.0)
    val = val * inside
    if not slope:
        return val
    return val, ((3.0 * c0 * t + 2.0 * c1) * t + c2) * inside


#: Dense table of the Delp spline for the production integrator's right-hand side: np.interp
#: is one compiled call where the spline costs ~15 small-array operations. Spacing 2e-5 in
#: normalised length keeps the linear-interpolation error below 2e-9 (h²/8·max|fl''|).
#: ``DELP_TABLE_Y`` (the spline there, clipped at 0) is computed on first access.
DELP_TABLE_X = np.linspace(0.401, 1.621, 61001)


def delp_force_length_fast(l_norm):
    """Delp factor from :data:`DELP_TABLE_X` by linear interpolation (error < 2e-9).

    Parameters
    ----------
    l_norm : array_like
        Normalised fibre length, as for :func:`delp_force_length`.

    Returns
    -------
    numpy.ndarray
        :func:`delp_force_length`'s factor to within 2e-9.
    """
    return np.interp(l_norm, DELP_TABLE_X, _delp_parts()["table_y"], left=0.0, right=0.0)


def delp_force_length(l_norm):
    """Delp et al. (1990) active force–length factor at normalised fibre length ``l_norm``.

    The natural cubic spline through :data:`DELP_POINTS`, clipped at 0 (module docstring).

    Parameters
    ----------
    l_norm : array_like
        Fibre length over optimal fibre length (dimensionless).

    Returns
    -------
    numpy.ndarray
        Active force–length factor (dimensionless, 0 to 1), the shape of ``l_norm``; 0 outside
        [0.401, 1.621].
    """
    return _delp(l_norm, slope=False)


def _sarcomere_points(p: SarcomereParams) -> tuple[np.ndarray, np.ndarray]:
    opt = 2.0 * p.thin_um + p.z_disc_um
    s = np.array([p.zero_short_um, p.thick_um + p.z_disc_um, opt, opt + p.bare_zone_um,
                  p.thick_um + 2.0 * p.thin_um + p.z_disc_um])
    f = np.array([0.0, p.force_at_thick_contact, 1.0, 1.0, 0.0])
    return s / opt, f


def sarcomere_force_length(l_norm, params: SarcomereParams | None = None):
    """Sarcomere-based force–length factor (000 §5.4; reconstruction in :class:`SarcomereParams`).

    Piecewise linear in sarcomere length; ``l_norm = 1`` is the 2.64 µm optimum. With the
    defaults: 0 below 0.492, 0.5 at 0.644, 1 on [1, 1.064], 0 above 1.606 — the same long-length
    reach as Delp's curve but with less force at short lengths (Delp gives 0.72 at 0.644).

    Parameters
    ----------
    l_norm : array_like
        Fibre length over optimal fibre length (dimensionless).
    params : SarcomereParams, optional
        Filament lengths [µm] and the short-length shape; default :class:`SarcomereParams()`.

    Returns
    -------
    numpy.ndarray
        Active force–length factor (dimensionless, 0 to 1), the shape of ``l_norm``.
    """
    x, f = _sarcomere_points(params or SarcomereParams())
    return np.interp(np.asarray(l_norm, dtype=float), x, f, left=0.0, right=0.0)


def force_length_and_slope(l_norm, kind: str = "delp", sarcomere: SarcomereParams | None = None):
    """Force–length factor and its slope d fl / d l_norm (for Jacobians).

    Parameters
    ----------
    l_norm : array_like
        Fibre length over optimal fibre length (dimensionless).
    kind : {"delp", "sarcomere"}, default "delp"
        The curve: :func:`delp_force_length` or :func:`sarcomere_force_length`.
    sarcomere : SarcomereParams, optional
        Parameters of the sarcomere curve; default :class:`SarcomereParams()`.

    Returns
    -------
    fl : numpy.ndarray
        Active force–length factor (dimensionless), the shape of ``l_norm``.
    slope : numpy.ndarray
        d fl / d l_norm (dimensionless), the shape of ``l_norm``: the spline's slope (Delp) or
        the linear piece's (sarcomere); 0 outside the curve's range and, for Delp, where the
        spline is clipped at 0.

    Raises
    ------
    ValueError
        If ``kind`` is not ``"delp"`` or ``"sarcomere"``.
    """
    if kind == "delp":
        return _delp(l_norm)
    if kind == "sarcomere":
        x, f = _sarcomere_points(sarcomere or SarcomereParams())
        l_norm = np.asarray(l_norm, dtype=float)
        val = np.interp(l_norm, x, f, left=0.0, right=0.0)
        seg = np.clip(np.searchsorted(x, l_norm) - 1, 0, x.size - 2)
        slope = (f[seg + 1] - f[seg]) / (x[seg + 1] - x[seg])
        return val, np.where((l_norm > x[0]) & (l_norm < x[-1]), slope, 0.0)
    raise ValueError(f"unknown force-length curve {kind!r} (use 'delp' or 'sarcomere')")


def force_length(l_norm, kind: str = "delp", sarcomere: SarcomereParams | None = None):
    """Active force–length factor by name: ``"delp"`` or ``"sarcomere"``.

    Parameters
    ----------
    l_norm, kind, sarcomere
        As for :func:`force_length_and_slope`.

    Returns
    -------
    numpy.ndarray
        Active force–length factor (dimensionless, 0 to 1), the shape of ``l_norm``.

    Raises
    ------
    ValueError
        For an unknown ``kind``.
    """
    if kind == "delp":
        return _delp(l_norm, slope=False)
    if kind == "sarcomere":
        return sarcomere_force_length(l_norm, sarcomere)
    raise ValueError(f"unknown force-length curve {kind!r} (use 'delp' or 'sarcomere')")


def pennation_angle(l_f, l_fo, alpha0):
    """Pennation angle (rad) at fibre length ``l_f`` (000 Eq. 3, 003 Eq. 4.2.2.5).

    ``ArcCsc[l_f·Csc[α0]/l_fo]`` = ``arcsin(l_fo·sin α0 / l_f)``: constant muscle thickness
    ``l_fo·sin α0`` (003 Eq. 4.2.2.6). Fibres shorter than the thickness are clipped to 90°.

    Parameters
    ----------
    l_f : array_like
        Fibre length [m].
    l_fo : array_like
        Optimal fibre length [m].
    alpha0 : array_like
        Pennation angle at optimal fibre length [rad].

    Returns
    -------
    numpy.ndarray
        Pennation angle [rad], in [0, π/2] for positive lengths; broadcast shape of the inputs.
    """
    ratio = np.asarray(l_fo, dtype=float) * np.sin(alpha0) / np.asarray(l_f, dtype=float)
    return np.arcsin(np.clip(ratio, -1.0, 1.0))


def tendon_stiffness(f0, l_ts, strain_at_f0=0.033):
    """Linear tendon stiffness (N/m) that gives ``strain_at_f0`` at force ``f0`` (000 App. A).

    Parameters
    ----------
    f0 : array_like
        Maximum isometric force [N].
    l_ts : array_like
        Tendon slack length [m].
    strain_at_f0 : float or array_like, default 0.033
        Tendon strain at force ``f0`` (dimensionless; 3.3 %, Zajac 1989).

    Returns
    -------
    numpy.ndarray
        Stiffness ``f0 / (strain_at_f0·l_ts)`` [N/m]; broadcast shape of the inputs.
    """
    return np.asarray(f0, dtype=float) / (strain_at_f0 * np.asarray(l_ts, dtype=float))


def tendon_force(l_t, l_ts, f0, strain_at_f0=0.033):
    """Tendon force (N) at tendon length ``l_t``: linear above slack, 0 at or below it.

    003 Eq. 4.2.2.8 keeps the tendon at slack length when the belly is short, and Eq. 4.2.2.9 is
    linear in the stretch, so the tendon pushes never: ``F_t = k_t·max(l_t − l_ts, 0)``.

    Parameters
    ----------
    l_t : array_like
        Tendon length [m].
    l_ts : array_like
        Tendon slack length [m].
    f0 : array_like
        Maximum isometric force of the muscle [N] (sets the stiffness, :func:`tendon_stiffness`).
    strain_at_f0 : float or array_like, default 0.033
        Tendon strain at force ``f0`` (dimensionless).

    Returns
    -------
    numpy.ndarray
        Tendon force [N], ≥ 0; broadcast shape of the inputs.
    """
    stretch = np.maximum(np.asarray(l_t, dtype=float) - l_ts, 0.0)
    return tendon_stiffness(f0, l_ts, strain_at_f0) * stretch


def fibre_velocity(f_fibre, f_iso, activation, f0, l_fo, hill: HillParams | None = None,
                   fl=None):
    """Fibre velocity (m/s, lengthening positive) for fibre force ``f_fibre`` (003 §4.2.2).

    ``f_iso`` = F0·A·fl (003 Eq. 4.2.2.11). With a = a_rel·F0 (·fl if ``a_scales_with_length``,
    then ``fl`` is required) and b = b_rel·l_fo:

    * shortening, F < F_iso (000 Eq. 6, 003 Eq. 4.2.2.1): ``v = b (F − F_iso) / (a·A + F)``;
    * lengthening, F > F_iso (003 Eq. 4.2.2.2, e = 1.25):
      ``v = b (1 − e) F_iso (F − F_iso) / ((a·A + F_iso)(F − e·F_iso))``.

    Reading chosen: Eq. 4.2.2.2 prints ``(a + ffol)``; it is taken as ``a·A + F_iso`` (``a`` the
    same activation-scaled term as Eq. 4.2.2.1), which makes dv/dF continuous at F = F_iso for
    every activation (at A = 1, the only case the seeds simulate, the two readings coincide).
    Above ``eccentric_linear_above``·F_iso the lengthening branch continues linearly with its
    slope there (the thesis's Eq. 4.2.2.3 error trap, which "never eventuated").

    Parameters
    ----------
    f_fibre : array_like
        Fibre force [N].
    f_iso : array_like
        Isometric force at the current length and activation, F0·A·fl [N] (floored at
        1e-9·F0).
    activation : array_like
        Activation A (dimensionless, 0 to 1).
    f0 : array_like
        Maximum isometric force F0 [N].
    l_fo : array_like
        Optimal fibre length [m].
    hill : HillParams, optional
        Force–velocity constants; default :class:`HillParams()`.
    fl : array_like, optional
        Force–length factor (dimensionless); required when ``hill.a_scales_with_length``.

    Returns
    -------
    numpy.ndarray
        Fibre velocity [m/s], lengthening positive; broadcast shape of the inputs.
    """
    hill = hill or HillParams()
    f = np.asarray(f_fibre, dtype=float)
    p = np.maximum(np.asarray(f_iso, dtype=float), 1e-9 * np.asarray(f0, dtype=float))
    a_act = hill.a_rel * np.asarray(f0, dtype=float) * np.asarray(activation, dtype=float)
    if hill.a_scales_with_length:
        a_act = a_act * np.asarray(fl, dtype=float)
    b = hill.b_rel_per_s * np.asarray(l_fo, dtype=float)
    e = hill.eccentric_asymptote
    # floor: with A = 0 and a slack tendon the Hill denominator is 0 (velocity indeterminate)
    conc = b * (f - p) / np.maximum(a_act + np.maximum(f, 0.0), 1e-12 * np.asarray(f0, dtype=float))
    ecc_c = b * (1.0 - e) * p / (a_act + p)
    f_ecc = f
    if hill.eccentric_linear_above is not None:
        r = hill.eccentric_linear_above
        f_lin = r * p
        f_ecc = np.minimum(f, f_lin)
    with np.errstate(divide="ignore", invalid="ignore"):   # the branch not taken may divide by 0
        ecc = ecc_c * (f_ecc - p) / (f_ecc - e * p)
    if hill.eccentric_linear_above is not None:
        # d/dF of ecc_c (F − p)/(F − e p) = ecc_c (1 − e) p / (F − e p)²
        slope = ecc_c * (1.0 - e) * p / (f_lin - e * p) ** 2
        ecc = ecc + slope * np.maximum(f - f_lin, 0.0)
    return np.where(f <= p, conc, ecc)


def hill_force(v, f_iso, activation, f0, l_fo, hill: HillParams | None = None, fl=None):
    """Fibre force (N) at fibre velocity ``v`` (m/s, lengthening positive).

    The inverse of :func:`fibre_velocity` without the linear continuation.

    Shortening: ``F = (b·F_iso + a·A·v)/(b − v)``, zero at ``v = −b·F_iso/(a·A)`` (v_max) and
    clipped at 0 beyond. Lengthening: ``F = F_iso (c − e·v·K)/(c − v·K)`` with c = b(1 − e)F_iso,
    K = a·A + F_iso, which tends to ``e·F_iso`` (1.25·F_iso) as v → ∞.

    Parameters
    ----------
    v : array_like
        Fibre velocity [m/s], lengthening positive.
    f_iso, activation, f0, l_fo, hill, fl
        As for :func:`fibre_velocity`: isometric force F0·A·fl [N], activation A, maximum
        isometric force F0 [N], optimal fibre length [m], the Hill constants and the
        force–length factor.

    Returns
    -------
    numpy.ndarray
        Fibre force [N], ≥ 0 in shortening; broadcast shape of the inputs.
    """
    hill = hill or HillParams()
    v = np.asarray(v, dtype=float)
    p = np.asarray(f_iso, dtype=float)
    a_act = hill.a_rel * np.asarray(f0, dtype=float) * np.asarray(activation, dtype=float)
    if hill.a_scales_with_length:
        a_act = a_act * np.asarray(fl, dtype=float)
    b = hill.b_rel_per_s * np.asarray(l_fo, dtype=float)
    e = hill.eccentric_asymptote
    conc = np.maximum((b * p + a_act * v) / (b - v), 0.0)
    c = b * (1.0 - e) * p
    k = a_act + p
    with np.errstate(divide="ignore", invalid="ignore"):
        ecc = p * (c - e * v * k) / (c - v * k)
    return np.where(v <= 0.0, conc, ecc)
