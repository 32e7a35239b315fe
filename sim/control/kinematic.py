"""The three kinematic (outer-loop) controllers of Sec. 3.1.

- ``CLASSIC`` (5): the Kanayama-type law
  v = vR cos(the) + k1 xe,  w = wR + vR (k2 ye + k3 sin(the)).
- ``FEEDFORWARD`` (9): the sliding-mode law re-derived from (8), (11), (12) as docs/paper.md says,
  with s1 = xe ye, s2 = the + atan(vR ye), sig(s) = (2/mu) tanh(mu s/2) and
  phi_y = vR/(1 + (vR ye)^2), phi_v = ye/(1 + (vR ye)^2):
  wf = [wR + phi_v vR' + phi_y vR sin(the) + eta2 sig(s2) + kappa2 s2] / (1 + phi_y xe),
  vf = ye wf + vR cos(the) + [xe (vR sin(the) - xe wf) + eta1 sig(s1) + kappa1 s1] / ye.
- ``INTEGRATED`` (10) = (9) + the feedback (14):
  v = vf + k1 xe,  w = wf + k2 vR ye sin(the)/the + k3 the.

The 1/ye of (9) is treated as named options held in the parameter array (see
:data:`PARAM_NAMES`): the terms eta1 sig(s1)/ye and kappa1 s1/ye have finite limits, and the
truly singular xe (vR sin(the) - xe wf)/ye is regularised (by default multiplied by
ye/(ye^2 + eps^2)). The denominator 1 + phi_y xe has its magnitude floored, keeping its sign.

:func:`control` is numba-compiled and allocation-free, callable from other jitted loops.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np
from numba import njit

CLASSIC = 0
FEEDFORWARD = 1
INTEGRATED = 2
#: Controller kinds by their CLI names.
KINDS: dict[str, int] = {"classic": CLASSIC, "feedforward": FEEDFORWARD, "integrated": INTEGRATED}
#: The kinds' names by number.
KIND_NAMES: dict[int, str] = {v: k for k, v in KINDS.items()}

# Ways to treat the singular term xe (vR sin(the) - xe wf) / ye of (9).
#: Multiply by ye/(ye^2 + eps^2) instead of dividing by ye (docs/paper.md; the default).
SINGULAR_DAMPED = 0
#: Divide by ye with |ye| floored at eps, keeping its sign (exact (9) wherever |ye| >= eps).
SINGULAR_CLAMP = 1
#: Divide by ye as printed (no treatment; blows up as ye -> 0, kept to show why).
SINGULAR_RAW = 2
SINGULAR_MODES: dict[str, int] = {
    "damped": SINGULAR_DAMPED,
    "clamp": SINGULAR_CLAMP,
    "raw": SINGULAR_RAW,
}

# Slots of the parameter array.
K1, K2, K3, ETA1, ETA2, KAPPA1, KAPPA2, MU1, MU2, EPS, FLOOR, SINGULAR, LIMITS = range(13)
#: Names of the parameter slots, in order (Sec. 4.1 values as defaults; docs/paper.md options).
PARAM_NAMES: tuple[str, ...] = (
    "k1",
    "k2",
    "k3",
    "eta1",
    "eta2",
    "kappa1",
    "kappa2",
    "mu1",
    "mu2",
    "eps",
    "floor",
    "singular",
    "limits",
)
_DEFAULTS: dict[str, float] = {
    "k1": 4.0,
    "k2": 6.0,
    "k3": 4.0,
    "eta1": 0.01,
    "eta2": 0.01,
    "kappa1": 5.0,
    "kappa2": 5.0,
    "mu1": 0.6,
    "mu2": 0.6,
    "eps": 0.1,  # regularisation width of the 1/ye singularity
    "floor": 0.1,  # least magnitude of the denominator 1 + phi_y xe (0 disables)
    "singular": float(SINGULAR_DAMPED),
    "limits": 1.0,  # 1: eta1 sig(s1)/ye and kappa1 s1/ye by their analytic limits; 0: regularised
}


#: The parameters each law reads: (5) its three gains; (9) the sliding-mode terms and the
#: treatment of its singularity; (10) both.
_SLIDING = ("eta1", "eta2", "kappa1", "kappa2", "mu1", "mu2", "eps", "floor", "singular", "limits")
USES: dict[int, tuple[str, ...]] = {
    CLASSIC: ("k1", "k2", "k3"),
    FEEDFORWARD: _SLIDING,
    INTEGRATED: ("k1", "k2", "k3", *_SLIDING),
}


def check_used(kind: int | str, names: Iterable[str]) -> None:
    """ValueError naming the parameters of ``names`` that law ``kind`` does not read (an
    override of one would silently change nothing), and those it does read."""
    k = kind_of(kind)
    unused = [n for n in names if n in PARAM_NAMES and n not in USES[k]]
    if unused:
        raise ValueError(
            f"the {KIND_NAMES[k]} law does not use {', '.join(unused)} "
            f"(its parameters: {', '.join(USES[k])})"
        )


def kind_of(kind: int | str) -> int:
    """A controller kind from its number or CLI name; ValueError for anything else."""
    if isinstance(kind, str):
        try:
            return KINDS[kind]
        except KeyError:
            raise ValueError(
                f"unknown kinematic controller {kind!r} (choose from {', '.join(KINDS)})"
            ) from None
    if int(kind) not in KIND_NAMES:
        raise ValueError(f"unknown kinematic controller kind {kind!r}")
    return int(kind)


def default_params(kind: int | str = INTEGRATED, **overrides: float | str) -> np.ndarray:
    """The parameter array (float64, slots :data:`PARAM_NAMES`) with the paper's defaults.

    Every kind uses the same layout (classic reads only k1..k3). Keyword overrides set slots by
    name; ``singular`` also accepts ``"damped"``, ``"clamp"`` or ``"raw"`` and ``limits`` a bool.
    """
    kind_of(kind)
    p = np.array([_DEFAULTS[name] for name in PARAM_NAMES], dtype=np.float64)
    for name, value in overrides.items():
        set_param(p, name, value)
    return p


def set_param(params: np.ndarray, name: str, value: float | str | bool) -> None:
    """Set one named slot of a parameter array in place, with a clear ValueError if invalid."""
    if name not in PARAM_NAMES:
        raise ValueError(f"unknown controller parameter {name!r} (known: {', '.join(PARAM_NAMES)})")
    if name == "singular" and isinstance(value, str):
        if value not in SINGULAR_MODES:
            raise ValueError(
                f"unknown singularity treatment {value!r} (choose from {', '.join(SINGULAR_MODES)})"
            )
        value = SINGULAR_MODES[value]
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"controller parameter {name} must be finite, got {value!r}")
    if name in ("mu1", "mu2") and x <= 0.0:
        raise ValueError(f"controller parameter {name} must be positive, got {x:g}")
    if name in ("eps", "floor") and x < 0.0:
        raise ValueError(f"controller parameter {name} must be >= 0, got {x:g}")
    if name == "singular" and x not in SINGULAR_MODES.values():
        raise ValueError(f"controller parameter singular must be 0, 1 or 2, got {x:g}")
    params[PARAM_NAMES.index(name)] = x


def params_dict(params: np.ndarray) -> dict[str, float]:
    """The parameter array as a name -> value mapping (for reports and JSON)."""
    return {name: float(params[i]) for i, name in enumerate(PARAM_NAMES)}


def params_from(kind: int | str, values: Mapping[str, float | str]) -> np.ndarray:
    """:func:`default_params` with overrides from a mapping."""
    return default_params(kind, **dict(values))


# --------------------------------------------------------------------------- the laws


@njit(cache=True, error_model="numpy")
def sig(s: float, mu: float) -> float:
    """The smoothed sign of (12): 2(1 - e^(-mu s)) / (mu (1 + e^(-mu s))) = (2/mu) tanh(mu s/2)."""
    return 2.0 / mu * math.tanh(0.5 * mu * s)


@njit(cache=True, error_model="numpy")
def _tanhc(z: float) -> float:
    """tanh(z)/z with its limit 1 at z = 0 (series near 0 avoids cancellation)."""
    if abs(z) < 1e-4:
        return 1.0 - z * z / 3.0
    return math.tanh(z) / z


@njit(cache=True, error_model="numpy")
def _over_ye(num: float, ye: float, eps: float, mode: int) -> float:
    """``num / ye`` with the chosen singularity treatment."""
    if mode == SINGULAR_DAMPED:
        return num * ye / (ye * ye + eps * eps) if (ye != 0.0 or eps != 0.0) else 0.0
    if mode == SINGULAR_CLAMP:
        if abs(ye) < eps:
            return num / (eps if ye >= 0.0 else -eps)
        return num / ye
    return num / ye


@njit(cache=True, error_model="numpy")
def feedforward(
    xe: float, ye: float, the: float, vr: float, wr: float, vrdot: float, params: np.ndarray
) -> tuple[float, float]:
    """The sliding-mode feed-forward law (9) (re-derived, regularised): ``(vf, wf)``."""
    return feedforward_trig(xe, ye, the, math.sin(the), math.cos(the), vr, wr, vrdot, params)


@njit(cache=True, error_model="numpy")
def feedforward_trig(
    xe: float,
    ye: float,
    the: float,
    sin_e: float,
    cos_e: float,
    vr: float,
    wr: float,
    vrdot: float,
    params: np.ndarray,
) -> tuple[float, float]:
    """:func:`feedforward` given ``sin(the)`` and ``cos(the)`` (a loop may have them already)."""
    eta1 = params[ETA1]
    eta2 = params[ETA2]
    kap1 = params[KAPPA1]
    kap2 = params[KAPPA2]
    mu1 = params[MU1]
    mu2 = params[MU2]
    eps = params[EPS]
    floor = params[FLOOR]
    mode = int(params[SINGULAR])
    q = 1.0 + (vr * ye) * (vr * ye)
    phi_y = vr / q
    phi_v = ye / q
    s1 = xe * ye
    s2 = the + math.atan(vr * ye)
    den = 1.0 + phi_y * xe
    if abs(den) < floor:
        den = floor if den >= 0.0 else -floor
    wf = (wr + phi_v * vrdot + phi_y * vr * sin_e + eta2 * sig(s2, mu2) + kap2 * s2) / den
    if params[LIMITS] != 0.0:
        # eta1 sig(xe ye)/ye = eta1 xe tanh(mu1 xe ye/2)/(mu1 xe ye/2) and kappa1 xe ye/ye =
        # kappa1 xe are smooth in ye: only the remaining term needs the singularity treatment.
        reach = eta1 * xe * _tanhc(0.5 * mu1 * s1) + kap1 * xe
        frac = _over_ye(xe * (vr * sin_e - xe * wf), ye, eps, mode) + reach
    else:
        frac = _over_ye(
            xe * (vr * sin_e - xe * wf) + eta1 * sig(s1, mu1) + kap1 * s1, ye, eps, mode
        )
    vf = ye * wf + vr * cos_e + frac
    return vf, wf


@njit(cache=True, error_model="numpy")
def control(
    kind: int,
    xe: float,
    ye: float,
    the: float,
    vr: float,
    wr: float,
    vrdot: float,
    params: np.ndarray,
) -> tuple[float, float]:
    """The commanded ``(v, w)`` of controller ``kind`` for the posture error (xe, ye, the).

    ``the`` must be wrapped to (-pi, pi] (as :func:`penps_sim.robot.kinematics.posture_error`
    returns it); ``vr``, ``wr``, ``vrdot`` are the reference's vR, omegaR and dvR/dt.
    """
    return control_trig(kind, xe, ye, the, math.sin(the), math.cos(the), vr, wr, vrdot, params)


@njit(cache=True, error_model="numpy")
def control_trig(
    kind: int,
    xe: float,
    ye: float,
    the: float,
    sin_e: float,
    cos_e: float,
    vr: float,
    wr: float,
    vrdot: float,
    params: np.ndarray,
) -> tuple[float, float]:
    """:func:`control` given ``sin(the)`` and ``cos(the)``, which a simulation loop can get
    from the headings' sines and cosines without calling sin and cos again."""
    k1 = params[K1]
    k2 = params[K2]
    k3 = params[K3]
    if kind == CLASSIC:
        return vr * cos_e + k1 * xe, wr + vr * (k2 * ye + k3 * sin_e)
    vf, wf = feedforward_trig(xe, ye, the, sin_e, cos_e, vr, wr, vrdot, params)
    if kind == FEEDFORWARD:
        return vf, wf
    # sin(the)/the, with its limit 1 at the = 0
    sinc = sin_e / the if abs(the) > 1e-6 else 1.0 - the * the / 6.0
    return vf + k1 * xe, wf + k2 * vr * ye * sinc + k3 * the


@njit(cache=True, error_model="numpy")
def sliding_surface(xe: float, ye: float, the: float, vr: float) -> tuple[float, float]:
    """The switching function (11): ``(s1, s2) = (xe ye, the + atan(vR ye))``."""
    return xe * ye, the + math.atan(vr * ye)


@njit(cache=True, error_model="numpy")
def lyapunov_classic(xe: float, ye: float, the: float, k2: float) -> float:
    """V = (xe^2 + ye^2)/2 + (1 - cos(the))/k2, the Lyapunov function of the classic law (5)."""
    return 0.5 * (xe * xe + ye * ye) + (1.0 - math.cos(the)) / k2
