"""Inner (velocity / servo) controllers, all behind one jitted kernel interface.

Every controller here is a plain ``@njit`` function ``sample(buf, ibuf, inputs, outputs) ->
int64`` over two flat buffers (the compiled-kernel contract, :mod:`penps.kernel`): ``inputs =
[e(k), de(k), dde(k)]`` are x1, x2, x3 of eq. (22) (the error, its first and its second
difference, computed by the host), ``outputs = [u(k)]``. ``buf`` holds the parameters first and
the state after them; ``ibuf`` follows the contract's layout (``IB_STEPS``: samples since
reset, ``IB_LAST_STEPS``: steps of the last sample = 1, ``IB_HALTED`` = 1). A sample returns 1
(one "step"), or -1 on a non-finite result. A small Python class per controller allocates
and initialises the buffers and exposes ``kernel`` (a :class:`penps.kernel.Kernel`, as
:attr:`penps.runtime.System.kernel`, without ``step`` and ``init``), ``reset()``,
``sample(e, de, dde) -> u`` and ``out_slot`` (the index of u in ``buf``), so a host loop
(the loops, the experiments) can take any of them from the registry :data:`INNER`
(:mod:`penps_sim.control.registry` hands them out by name), or a compiled penps System.

The PIDMC law (22)-(30), as ``docs/paper.md`` resolves it, with the exact order of operations that
``models/pidmc.penps`` performs (so the two agree to the last bit on ordinary inputs):

- branches: P has weight w1 and input x2 = de, I has w2 and x1 = e, D has w3 and x3 = dde;
- zones (30): N = min(|e|/emax, 1); Co1 = zones*(M1 - N) + (1 - zones), Co2 = zones*(N - M2)
  + (1 - zones); the PD zone (Co1 < 0, i.e. N > M1) drops I, the PI zone (Co2 < 0, N < M2)
  drops D; ``zones = 0`` keeps all three;
- learning (27) in causal order, only for the active branches: S = sgn approximation of
  u(k-1), ac = (-Q)*S_um(k-1) + (P*e(k))*S, w_i <- max(w_i + zeta_i*K*x_i(k-1)*ac, w_floor),
  where S_um(k-1) = sum of w_j x_j(k-1) over the branches active at k-1 (the raw weighted sum
  that produced the last increment);
- normalisation (29) over the active branches: u(k) = u(k-1) + K*S_um(k)/sum|w_i|; if every
  active weight is 0 the increment is skipped (the membrane's Pr5 gate stays closed).

sgn approximation (``sgn_mode``): 0 = sgn(u(k-1)) (the paper), 1 = tanh(sgn_gain*u(k-1)) (the
sigmoid the paper mentions), 2 = +1 (the plant gain is known to be positive).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from numba import njit

from penps.kernel import IB_HALTED, IB_LAST_STEPS, IB_STEPS, Kernel, new_ibuf


@njit(cache=True, inline="always")
def _count(ibuf: np.ndarray) -> None:
    ibuf[IB_STEPS] += np.uint64(1)
    ibuf[IB_LAST_STEPS] = np.uint64(1)
    ibuf[IB_HALTED] = np.uint64(1)


@njit(cache=True, inline="always")
def _finish(ibuf: np.ndarray, outputs: np.ndarray, u: float) -> int:
    """Every sample's end: u out, the counters, 1 (one step) or -1 if u is not finite."""
    outputs[0] = u
    _count(ibuf)
    return 1 if math.isfinite(u) else -1


@njit(cache=True, inline="always")
def _clip(x: float, lim: float) -> float:
    """x clamped to [-lim, lim] (nan passes through)."""
    if x > lim:
        return lim
    if x < -lim:
        return -lim
    return x


@njit(cache=True, inline="always")
def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


# --------------------------------------------------------------------------- PIDMC

PIDMC_PARAMS: tuple[str, ...] = (
    "K",
    "zeta1",
    "zeta2",
    "zeta3",
    "P",
    "Q",
    "w1_0",
    "w2_0",
    "w3_0",
    "M1",
    "M2",
    "emax",
    "zones",
    "sgn_mode",
    "sgn_gain",
    "w_floor",
)
#: Sec. 4.2 constants; zones and the sgn choice as docs/paper.md; no weight floor.
PIDMC_DEFAULTS: dict[str, float] = {
    "K": 0.02,
    "zeta1": 12.0,
    "zeta2": 3.0,
    "zeta3": 6.0,
    "P": 2.0,
    "Q": 1.0,
    "w1_0": 0.34,
    "w2_0": 0.32,
    "w3_0": 0.33,
    "M1": 0.8,
    "M2": 0.2,
    "emax": 2.0,
    "zones": 1.0,
    "sgn_mode": 0.0,
    "sgn_gain": 1.0,
    "w_floor": -1e300,  # no floor
}
PIDMC_STATE: tuple[str, ...] = ("u", "w1", "w2", "w3", "xl1", "xl2", "xl3", "sum")


@njit(cache=True, error_model="numpy")
def pidmc_sample(buf: np.ndarray, ibuf: np.ndarray, inputs: np.ndarray, outputs: np.ndarray) -> int:
    """One PIDMC sample (law (22)-(30)); see the module docstring for the exact law."""
    e = inputs[0]
    de = inputs[1]
    dde = inputs[2]
    K = buf[0]
    P = buf[4]
    Q = buf[5]
    M1 = buf[9]
    M2 = buf[10]
    emax = buf[11]
    zones = buf[12]
    mode = buf[13]
    gain = buf[14]
    w_floor = buf[15]
    s0 = 16
    u = buf[s0]
    xl1 = buf[s0 + 4]
    xl2 = buf[s0 + 5]
    xl3 = buf[s0 + 6]
    sum_prev = buf[s0 + 7]
    # zones (30), as Pr1/Pr3 and the E_c gates of Pr2/Pr4 decide them
    n = abs(e) / emax
    if n > 1.0:
        n = 1.0
    co1 = zones * (M1 - n) + (1.0 - zones)
    co2 = zones * (n - M2) + (1.0 - zones)
    use_i = not (co1 < 0.0)
    use_d = not (co2 < 0.0)
    # the gradient factor of (27): its Q part from S_um(k-1), then its P part
    # the model evaluates (mode == 0)*sgn(u) + (mode == 1)*tanh(gain u) + (mode == 2); the
    # terms it multiplies by 0 are exact zeros, so picking the one term gives the same value
    if mode == 0.0:
        s = _sgn(u)
    elif mode == 1.0:
        s = math.tanh(gain * u)
    elif mode == 2.0:
        s = 1.0
    else:
        s = 0.0
    ac = (-Q) * sum_prev
    ac = ac + (P * e) * s
    # learning and accumulation, branch by branch in the model's program order (P, I, D)
    w1 = buf[s0 + 1] + buf[1] * K * xl2 * ac
    if w1 < w_floor:
        w1 = w_floor
    total = w1 * de
    abs_sum = -abs(w1)
    if use_i:
        w2 = buf[s0 + 2] + buf[2] * K * xl1 * ac
        if w2 < w_floor:
            w2 = w_floor
        buf[s0 + 2] = w2
        total = total + w2 * e
        abs_sum = abs_sum + (-abs(w2))
    if use_d:
        w3 = buf[s0 + 3] + buf[3] * K * xl3 * ac
        if w3 < w_floor:
            w3 = w_floor
        buf[s0 + 3] = w3
        total = total + w3 * dde
        abs_sum = abs_sum + (-abs(w3))
    buf[s0 + 1] = w1
    # normalisation (29); abs_sum holds -sum|w| as the membrane's Sum_all does
    if min(total, abs_sum) < 0.0:
        u = u + 0.5 * ((-2.0 * K * total) / abs_sum)
    buf[s0] = u
    buf[s0 + 4] = e
    buf[s0 + 5] = de
    buf[s0 + 6] = dde
    buf[s0 + 7] = total
    return _finish(ibuf, outputs, u)


# --------------------------------------------------------------------------- incremental PID


@njit(cache=True, inline="always", error_model="numpy")
def _normalised_step(
    u: float, K: float, wp: float, wi: float, wd: float, e: float, de: float, dde: float
) -> float:
    """u(k-1) + K (wP de + wI e + wD dde) / (|wP|+|wI|+|wD|): the normalised incremental law."""
    norm = abs(wp) + abs(wi) + abs(wd)
    return u + K * (wp * de + wi * e + wd * dde) / norm


@njit(cache=True, error_model="numpy")
def incremental_pid_sample(
    buf: np.ndarray, ibuf: np.ndarray, inputs: np.ndarray, outputs: np.ndarray
) -> int:
    """Normal incremental PID: u(k) = u(k-1) + K (wP de + wI e + wD dde) / (|wP|+|wI|+|wD|)."""
    u = _normalised_step(buf[4], buf[0], buf[1], buf[2], buf[3], inputs[0], inputs[1], inputs[2])
    buf[4] = u
    return _finish(ibuf, outputs, u)


# --------------------------------------------------------------------------- Hebb PID


@njit(cache=True, error_model="numpy")
def hebb_pid_sample(
    buf: np.ndarray, ibuf: np.ndarray, inputs: np.ndarray, outputs: np.ndarray
) -> int:
    """Single-neuron adaptive PID with supervised Hebb learning (refs [5,48], docs/paper.md).

    w_i(k) = w_i(k-1) + eta_i e(k) u(k-1) x_i(k-1); u(k) = u(k-1) + K sum w_i x_i(k)/sum|w_i|.
    """
    e = inputs[0]
    de = inputs[1]
    dde = inputs[2]
    K = buf[0]
    u = buf[7]
    w1 = buf[8] + buf[1] * e * u * buf[12]  # P: x = de
    w2 = buf[9] + buf[2] * e * u * buf[11]  # I: x = e
    w3 = buf[10] + buf[3] * e * u * buf[13]  # D: x = dde
    u = _normalised_step(u, K, w1, w2, w3, e, de, dde)
    buf[7] = u
    buf[8] = w1
    buf[9] = w2
    buf[10] = w3
    buf[11] = e
    buf[12] = de
    buf[13] = dde
    return _finish(ibuf, outputs, u)


# --------------------------------------------------------------------------- positional PID


@njit(cache=True, error_model="numpy")
def positional_pid_sample(
    buf: np.ndarray, ibuf: np.ndarray, inputs: np.ndarray, outputs: np.ndarray
) -> int:
    """Positional PID: u = Kp e + Ki sum(e ts) + Kd de/ts, optionally clamped to +-u_max."""
    e = inputs[0]
    ts = buf[3]
    integral = buf[5] + e * ts
    u = buf[0] * e + buf[1] * integral + buf[2] * inputs[1] / ts
    u = _clip(u, buf[4])
    buf[5] = integral
    buf[6] = u
    return _finish(ibuf, outputs, u)


# --------------------------------------------------------------------------- NNSMC

#: RBF centres of the NNSMC network: a 5 x 5 grid over (e/e_ref, de_dt/de_ref) in [-2, 2]^2.
NNSMC_GRID = 5
_NN_OFFSET = 13  # first weight slot in buf (after 11 params, u and the integral)


@njit(cache=True, error_model="numpy")
def nnsmc_sample(buf: np.ndarray, ibuf: np.ndarray, inputs: np.ndarray, outputs: np.ndarray) -> int:
    """RBF-network sliding-mode controller (after ref [21]); the design is in :class:`NNSMC`."""
    e = inputs[0]
    ts = buf[0]
    lam = buf[1]
    b_hat = buf[2]
    k_s = buf[3]
    eta = buf[4]
    phi = buf[5]
    gamma = buf[6]
    width = buf[7]
    e_ref = buf[8]
    de_ref = buf[9]
    u_max = buf[10]
    integral = buf[12] + e * ts
    s = e + lam * integral
    de_dt = inputs[1] / ts
    z1 = e / e_ref
    z2 = de_dt / de_ref
    # network output f_hat = W . h(z) and the adaptive law dW = gamma s h dt
    f_hat = 0.0
    g = NNSMC_GRID
    inv = 1.0 / (2.0 * width * width)
    for i in range(g):
        c1 = -2.0 + 4.0 * i / (g - 1)
        for j in range(g):
            c2 = -2.0 + 4.0 * j / (g - 1)
            d = (z1 - c1) * (z1 - c1) + (z2 - c2) * (z2 - c2)
            h = math.exp(-d * inv)
            idx = _NN_OFFSET + i * g + j
            f_hat += buf[idx] * h
            buf[idx] += gamma * s * h * ts
    sat = _clip(s / phi, 1.0)
    u = _clip((f_hat + lam * e + eta * sat + k_s * s) / b_hat, u_max)
    buf[11] = u
    buf[12] = integral
    return _finish(ibuf, outputs, u)


# --------------------------------------------------------------------------- Python classes


def _initial_weights(params: dict[str, float], state: np.ndarray) -> None:
    """w1..w3 (state slots 1-3, after u) from the parameters w1_0..w3_0."""
    state[1] = params["w1_0"]
    state[2] = params["w2_0"]
    state[3] = params["w3_0"]


class InnerController:
    """Base of the hand-written inner controllers: named params, buffers, kernel, reset.

    Subclasses set ``NAME``, ``PARAMS`` (names in buffer order), ``DEFAULTS``, ``N_STATE``,
    ``OUT_SLOT`` (u's index) and the jitted ``_SAMPLE``, and fill the initial state in
    :meth:`_init_state`. Unknown parameter names raise ValueError naming the known ones.
    """

    NAME: ClassVar[str] = ""
    PARAMS: ClassVar[tuple[str, ...]] = ()
    DEFAULTS: ClassVar[dict[str, float]] = {}
    N_STATE: ClassVar[int] = 0
    OUT_REL: ClassVar[int] = 0  # u's index relative to the state block
    _SAMPLE: ClassVar[Callable[..., int]]

    def __init__(self, **params: float):
        unknown = [k for k in params if k not in self.PARAMS]
        if unknown:
            raise ValueError(
                f"{self.NAME}: unknown parameter(s) {', '.join(unknown)} "
                f"(known: {', '.join(self.PARAMS)})"
            )
        self.params: dict[str, float] = {
            **self.DEFAULTS,
            **{k: float(v) for k, v in params.items()},
        }
        n_p = len(self.PARAMS)
        self.buf = np.zeros(n_p + self.N_STATE, dtype=np.float64)
        self.ibuf = new_ibuf()
        self._in = np.zeros(3, dtype=np.float64)
        self._out = np.zeros(1, dtype=np.float64)
        self.reset()

    @property
    def out_slot(self) -> int:
        """The index of the last output u in ``buf``."""
        return len(self.PARAMS) + self.OUT_REL

    @property
    def kernel(self) -> Kernel:
        """``sample``, ``buf`` and ``ibuf`` for a host's own jitted loop."""
        return Kernel(type(self)._SAMPLE, self.buf, self.ibuf)

    def reset(self) -> None:
        """Parameters written into ``buf``, state to its initial values, counters cleared."""
        for i, name in enumerate(self.PARAMS):
            self.buf[i] = self.params[name]
        self.buf[len(self.PARAMS) :] = 0.0
        self._init_state(self.buf[len(self.PARAMS) :])
        self.ibuf[:] = 0

    def _init_state(self, state: np.ndarray) -> None:
        pass

    def sample(self, e: float, de: float, dde: float) -> float:
        """One sample from Python (tests, small scripts); raises on a non-finite result."""
        self._in[0] = e
        self._in[1] = de
        self._in[2] = dde
        if type(self)._SAMPLE(self.buf, self.ibuf, self._in, self._out) < 0:
            raise FloatingPointError(f"{self.NAME}: non-finite control value")
        return float(self._out[0])

    @property
    def state(self) -> dict[str, float]:
        """The state block (name -> value) where a subclass names it, else by index."""
        names = getattr(self, "STATE_NAMES", ())
        block = self.buf[len(self.PARAMS) :]
        if names:
            return {n: float(block[i]) for i, n in enumerate(names)}
        return {str(i): float(v) for i, v in enumerate(block)}


class PIDMC(InnerController):
    """The hand-written PID membrane controller (law (22)-(30), see the module docstring)."""

    NAME = "pidmc-hand"
    PARAMS = PIDMC_PARAMS
    DEFAULTS = PIDMC_DEFAULTS
    N_STATE = len(PIDMC_STATE)
    STATE_NAMES = PIDMC_STATE
    OUT_REL = 0
    _SAMPLE = pidmc_sample

    def _init_state(self, state: np.ndarray) -> None:
        _initial_weights(self.params, state)

    @property
    def weights(self) -> tuple[float, float, float]:
        """The current (w1, w2, w3) = (P, I, D) weights."""
        s = len(self.PARAMS)
        return (float(self.buf[s + 1]), float(self.buf[s + 2]), float(self.buf[s + 3]))


class IncrementalPID(InnerController):
    """The normal incremental PID: PIDMC's controller with fixed normalised weights, no zones."""

    NAME = "pid"
    PARAMS = ("K", "w1_0", "w2_0", "w3_0")
    DEFAULTS = {"K": 0.02, "w1_0": 0.34, "w2_0": 0.32, "w3_0": 0.33}
    N_STATE = 1
    STATE_NAMES = ("u",)
    _SAMPLE = incremental_pid_sample


class HebbPID(InnerController):
    """Single-neuron adaptive PID with supervised Hebb learning (refs [5,48], docs/paper.md)."""

    NAME = "hebb"
    PARAMS = ("K", "eta1", "eta2", "eta3", "w1_0", "w2_0", "w3_0")
    DEFAULTS = {
        "K": 0.02,
        "eta1": 0.40,
        "eta2": 0.35,
        "eta3": 0.40,
        "w1_0": 0.1,
        "w2_0": 0.1,
        "w3_0": 0.1,
    }
    N_STATE = 7
    STATE_NAMES = ("u", "w1", "w2", "w3", "xl1", "xl2", "xl3")
    _SAMPLE = hebb_pid_sample

    def _init_state(self, state: np.ndarray) -> None:
        _initial_weights(self.params, state)


class PositionalPID(InnerController):
    """Positional PID u = Kp e + Ki integral(e) + Kd de/dt (Sec. 4.2's conventional PID)."""

    NAME = "positional"
    PARAMS = ("Kp", "Ki", "Kd", "ts", "u_max")
    DEFAULTS = {"Kp": 25.0, "Ki": 4.0, "Kd": 7.0, "ts": 0.001, "u_max": math.inf}
    N_STATE = 2
    STATE_NAMES = ("integral", "u")
    OUT_REL = 1
    _SAMPLE = positional_pid_sample


class NNSMC(InnerController):
    """RBF-network sliding-mode controller for a first-order channel x_dot = f + b u.

    Design (after ref [21], which partitions the network per channel; here one instance per
    channel): the tracking error e = x_d - x obeys e_dot = F - b u with F = x_d_dot - f unknown.
    Sliding surface s = e + lam * integral(e). An RBF network (5 x 5 Gaussians of width
    ``width`` over (e/e_ref, e_dot/de_ref)) estimates F: F_hat = W . h. Control
    u = (F_hat + lam e + eta sat(s/phi) + k_s s) / b_hat, with the boundary layer ``phi``
    (sat = clip to [-1, 1]) and the adaptive law W_dot = gamma s h (from V = s^2/2 +
    |W - W*|^2/(2 gamma)), integrated by Euler at ``ts``. ``b_hat`` is the nominal input gain.
    """

    NAME = "nnsmc"
    PARAMS = (
        "ts",
        "lam",
        "b_hat",
        "k_s",
        "eta",
        "phi",
        "gamma",
        "width",
        "e_ref",
        "de_ref",
        "u_max",
    )
    DEFAULTS = {
        "ts": 0.001,
        "lam": 10.0,
        "b_hat": 25.0,
        "k_s": 20.0,
        "eta": 2.0,
        "phi": 0.02,
        "gamma": 50.0,
        "width": 0.7,
        "e_ref": 0.1,
        "de_ref": 2.0,
        "u_max": math.inf,
    }
    STATE_NAMES = ("u", "integral")  # then the network weights
    N_STATE = 2 + NNSMC_GRID * NNSMC_GRID
    OUT_REL = 0
    _SAMPLE = nnsmc_sample


class PIDMCEnps:
    """PIDMC run by the compiled membrane model ``models/pidmc.penps`` (engine "jit"), compiled
    through the public facade (``penps.load(...).compile(...)``).

    Same parameter names as :class:`PIDMC` (plus ``big``, the enzyme level); ``kernel`` is
    the compiled System's kernel (fields ``sample``, ``buf``, ``ibuf``, and ``step``, ``init``).
    """

    NAME = "pidmc"

    def __init__(self, *, engine: str = "jit", **params: float):
        self._build(engine, "float", params)

    @classmethod
    def in_format(cls, number: str, **params: float) -> PIDMCEnps:
        """The model compiled by the jit in the number format ``number`` (``"float"``, or
        ``"fixed:W.F"`` with ``W <= 32``; the values still cross the kernel boundary as
        doubles). Raises PenpsError where a parameter or initial value does not fit."""
        obj = cls.__new__(cls)
        obj._build("jit", number, params)
        return obj

    def _build(self, engine: str, number: str, params: dict[str, float]) -> None:
        model = load_pidmc_model()
        known = [p.name for p in model.ir.params]
        unknown = [k for k in params if k not in known]
        if unknown:
            raise ValueError(
                f"pidmc: unknown parameter(s) {', '.join(unknown)} (known: {', '.join(known)})"
            )
        self.system = model.compile(engine=engine, params=params, number=number)
        self._in = np.zeros(3, dtype=np.float64)
        self._out = np.zeros(1, dtype=np.float64)

    @property
    def out_slot(self) -> int:
        """The index of u (the variable ``Ucur``) in ``buf``."""
        return self.system.index("Ucur")

    @property
    def kernel(self) -> Any:
        """The compiled system's :class:`penps.runtime.Kernel`, for a host's jitted loop."""
        return self.system.kernel

    def reset(self) -> None:
        """Initial values from the (current) parameters, counters cleared."""
        self.system.reset()

    def sample(self, e: float, de: float, dde: float) -> float:
        """One host sample from Python; raises PenpsRuntimeError naming the program."""
        self._in[0] = e
        self._in[1] = de
        self._in[2] = dde
        return float(self.system.sample(self._in)[0])

    def failure_message(self) -> str:
        """After a kernel call returned -1: the membrane's account (program, step, values)."""
        message = self.system.error_message()
        return message if message is not None else "runtime error (no details recorded)"

    @property
    def weights(self) -> tuple[float, float, float]:
        """The current (w_1, w_2, w_3) = (P, I, D) weights of the membrane."""
        s = self.system
        return (s["w_1"], s["w_2"], s["w_3"])


def failure_text(ctl: Any) -> str:
    """Why a controller's kernel returned -1, as one line (details where the controller has
    them, e.g. the membrane model's program and values)."""
    explain = getattr(ctl, "failure_message", None)
    if explain is not None:
        return " ".join(explain().split())
    recorded = getattr(ctl, "error_message", None)  # a penps System passed as the controller
    message = recorded() if recorded is not None else None
    if message is not None:
        return " ".join(message.split())
    return f"{getattr(ctl, 'NAME', 'controller')}: non-finite control value"


def pidmc_model_path() -> str:
    """The path of the shipped ``models/pidmc.penps`` (package data ``penps_models``)."""
    from penps_sim.shipped import shipped_path

    return str(shipped_path("pidmc.penps"))


@functools.cache
def load_pidmc_model() -> Any:
    """The loaded (parsed, checked, lowered) PIDMC membrane model, once per process
    (``load_pidmc_model.cache_clear()`` forgets it)."""
    from penps.pipeline import load

    return load(pidmc_model_path())


#: Every inner controller by name (the names of ``--inner`` and of every table and figure,
#: :mod:`penps_sim.names`); each value builds one instance from keyword parameters.
INNER: dict[str, Callable[..., Any]] = {
    "pidmc": PIDMCEnps,
    "pidmc-hand": PIDMC,
    "pid": IncrementalPID,
    "hebb": HebbPID,
    "positional": PositionalPID,
    "nnsmc": NNSMC,
}
