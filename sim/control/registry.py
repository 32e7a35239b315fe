"""The inner controllers by name, as a host loop takes them: :class:`InnerKernel`.

:func:`make_inner` builds one controller of :data:`penps_sim.control.inner.INNER` by name, with
the robot loop's parameter defaults (:data:`DEFAULT_INNER_PARAMS`), and hands it out as an
:class:`InnerKernel` (its kernel-contract ``sample`` and buffers, ``reset``, the slots the
anti-windup clamp writes); :func:`adapt` does the same for a controller object built
elsewhere (a compiled :class:`penps.runtime.System`, say). The loops
(:mod:`penps_sim.loops.closed_loop`, the MuJoCo backend, the tuning) take controllers from here
only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from penps_sim.control.inner import INNER
from penps_sim.control.kernels import host_sample


@dataclass
class InnerKernel:
    """One inner controller instance as the loop needs it.

    ``sample`` is a jitted ``(buf, ibuf, inputs, outputs) -> int64`` (checked by
    :func:`penps_sim.control.kernels.host_sample`: a host loop compiles it in, or takes it as a
    first-class function); ``reset`` restores its initial state; ``out_slot`` is the index in
    ``buf`` of its stored last output (-1: none), ``sync_slots`` further slots that hold a copy
    of it (the membrane model keeps u(k-1) in ``sg`` too, for the sign of (27)); the
    anti-windup clamp writes all of them.
    """

    name: str
    sample: Any
    buf: np.ndarray
    ibuf: np.ndarray
    reset: Callable[[], None]
    out_slot: int = -1
    owner: Any = None  # the object that owns the buffers (kept alive)
    sync_slots: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        self.sample = host_sample(self.sample)

    @property
    def slots(self) -> np.ndarray:
        """Every slot the anti-windup clamp writes (int64 array, maybe empty)."""
        s = ([self.out_slot] if self.out_slot >= 0 else []) + list(self.sync_slots)
        return np.array(s, dtype=np.int64)


#: Per inner controller parameter overrides for the robot loop. PIDMC keeps the paper's
#: constants and its sgn(u(k-1)) gradient, plus a weight floor: in a velocity loop u changes
#: sign whenever the robot brakes, sgn(u) then has the wrong sign for the plant's Jacobian
#: (which is +gain), learning drives the weights negative and the controller runs away (the
#: lane path diverged without the floor). A floor of 0.05 keeps every branch alive.
DEFAULT_INNER_PARAMS: dict[str, dict[str, float]] = {
    "pidmc": {"w_floor": 0.05},
    "pidmc-hand": {"w_floor": 0.05},
}


def inner_names() -> list[str]:
    """Names accepted by :func:`make_inner`: the keys of
    :data:`penps_sim.control.inner.INNER`."""
    return list(INNER)


def make_inner(name: str, **params: float) -> InnerKernel:
    """Build one inner controller by name, with :data:`DEFAULT_INNER_PARAMS` under ``params``.

    ``pidmc`` is the compiled membrane model, ``pidmc-hand`` the hand-written law. A registry
    entry may also build a ready :class:`InnerKernel` (a controller that is no object of
    :mod:`penps_sim.control.inner`).
    """
    if name not in INNER:
        raise ValueError(f"unknown inner controller {name!r} (known: {', '.join(INNER)})")
    merged = {**DEFAULT_INNER_PARAMS.get(name, {}), **params}
    obj = INNER[name](**merged)
    if isinstance(obj, InnerKernel):
        return obj
    return adapt(name, obj)


def adapt(name: str, obj: Any) -> InnerKernel:
    """An :class:`InnerKernel` for a controller object of :mod:`penps_sim.control.inner` or a
    compiled :class:`penps.runtime.System` (engine "jit"): anything with ``kernel`` (fields
    ``sample``, ``buf``, ``ibuf``) and ``reset()``. ``out_slot``, where the object has one, is the
    slot the anti-windup clamp writes; a bare System has none (-1)."""
    kernel = obj.kernel
    slot = int(getattr(obj, "out_slot", -1))
    sync: tuple[int, ...] = ()
    system = getattr(obj, "system", None)
    if system is not None:  # the compiled membrane model: u(k-1) also lives in `sg`
        try:
            sync = (int(system.index("sg")),)
        except (KeyError, ValueError, AttributeError):
            sync = ()
    return InnerKernel(name, kernel.sample, kernel.buf, kernel.ibuf, obj.reset, slot, obj, sync)
