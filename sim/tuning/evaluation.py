"""One evaluation of a controller's parameters: named values -> full-loop runs -> one number.

This is the stage that ``penps sim tune`` and ``penps sim campaign`` share, and the only code a
worker process runs. Everything a worker receives is names and numbers (:class:`Case`,
:class:`Task`): it resolves the trajectory, loads and compiles the membrane model from its
source text itself (cached per process, and on disk by penps's compile cache), builds the inner
controllers and runs :func:`penps_sim.loops.closed_loop.run_loop`. No compiled code and no
controller object is ever pickled, so any process with penps installed can be a worker.

Parameters are named by group, ``kinematic.NAME`` (the kinematic law's ``--param`` names),
``loop.NAME`` (the inner-loop shaping, ``--loop-param``) and ``inner.NAME`` (the inner
controller's own: the membrane model's ``param``\\ s for ``pidmc``, the gains of ``pid`` and
``hebb``); a bare ``NAME`` is accepted where only one group has it.

The metric of a run is one of :data:`METRICS` of the posture error (xe, ye, the), as integrals
over the run by left rectangles (:mod:`penps_sim.loops.metrics`; ISE is the same number
``track`` prints). A run that fails (a controller's runtime error, a non-finite value, an
exception while running) gets the finite penalty ``penalty * (2 - k/n)`` (k of n samples run):
always above the penalty, and less the longer the run lasted. A finished run's metric is capped
at the penalty, so a failure never ranks better than a finished run. Outcomes say which of the
two they are."""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from penps_sim.control import kinematic as kc
from penps_sim.control.registry import InnerKernel, inner_names, make_inner
from penps_sim.loops import closed_loop as cl
from penps_sim.robot import dynamics as dyn

#: The metrics a run can be scored by (integrals of the posture error over the run).
METRICS: tuple[str, ...] = ("ISE", "ITSE", "IAE", "ITAE")
#: The default penalty of a failed run (see the module docstring).
DEFAULT_PENALTY = 1e6
#: Parameter groups, in the order names are looked up.
GROUPS: tuple[str, ...] = ("kinematic", "loop", "inner")
#: Choices, not quantities: they cannot be tuned (set them with --param and friends).
DISCRETE: dict[str, frozenset[str]] = {
    "kinematic": frozenset({"singular", "limits"}),
    "loop": frozenset({"substeps"}),
    "inner": frozenset({"zones", "sgn_mode"}),
}
#: Inner-controller parameters whose law has a domain: name -> (test, what it must be).
_INNER_DOMAIN: dict[str, tuple[str, str]] = {
    "K": ("positive", "positive"),
    "emax": ("positive", "positive"),
    "ts": ("positive", "positive"),
    "phi": ("positive", "positive"),
    "width": ("positive", "positive"),
    "e_ref": ("positive", "positive"),
    "de_ref": ("positive", "positive"),
    "b_hat": ("positive", "positive"),
    "M1": ("unit", "in [0, 1]"),
    "M2": ("unit", "in [0, 1]"),
    "zeta1": ("nonneg", ">= 0"),
    "zeta2": ("nonneg", ">= 0"),
    "zeta3": ("nonneg", ">= 0"),
    "eta1": ("nonneg", ">= 0"),
    "eta2": ("nonneg", ">= 0"),
    "eta3": ("nonneg", ">= 0"),
}


class SpaceError(ValueError):
    """A parameter name or value that cannot be used (one line, names the option)."""


# --------------------------------------------------------------------------- parameters


_DEFAULTS: dict[str, dict[str, float]] = {}


def _owner_params(owner: Any) -> dict[str, float]:
    """The parameters of a controller object: its ``params``, or a compiled System's."""
    system = getattr(owner, "system", None)
    if system is not None:
        return {k: float(v) for k, v in system.params.as_dict().items()}
    return {k: float(v) for k, v in owner.params.items()}


def inner_defaults(inner: str) -> dict[str, float]:
    """Every parameter of inner controller ``inner`` with the value the loop uses by default
    (read from a controller built as the loop builds it; cached per process)."""
    hit = _DEFAULTS.get(inner)
    if hit is None:
        with _BUILD_LOCK:
            try:
                kernel = make_inner(inner)
            except ValueError:
                known = ", ".join(dict.fromkeys([*inner_names(), "pidmc-hand"]))
                raise SpaceError(f"unknown inner controller {inner!r} (known: {known})") from None
            hit = _DEFAULTS[inner] = _owner_params(kernel.owner)
    return dict(hit)


def group_defaults(group: str, kinematic: str, inner: str) -> dict[str, float]:
    """The default value of every parameter of ``group`` for this kinematic law and inner."""
    if group == "kinematic":
        return kc.params_dict(kc.default_params(kinematic))
    if group == "loop":
        lp = cl.loop_params(inner)
        return {n: float(lp[i]) for i, n in enumerate(cl.LOOP_NAMES)}
    return inner_defaults(inner)


def check_value(group: str, key: str, value: float, kinematic: str, inner: str) -> None:
    """Raise ValueError when the law of ``group`` rejects ``key = value``."""
    if not math.isfinite(value):
        raise ValueError(f"{key} must be finite, got {value!r}")
    if group == "kinematic":
        kc.set_param(kc.default_params(kinematic), key, value)
    elif group == "loop":
        cl.loop_params(inner, **{key: value})
    else:
        test, what = _INNER_DOMAIN.get(key, ("any", ""))
        bad = (
            (test == "positive" and not value > 0.0)
            or (test == "nonneg" and not value >= 0.0)
            or (test == "unit" and not 0.0 <= value <= 1.0)
        )
        if bad:
            raise ValueError(f"inner parameter {key} must be {what}, got {value:g}")


def qualify(name: str, kinematic: str, inner: str) -> tuple[str, str]:
    """``(group, key)`` of a parameter name, bare or ``group.key``; SpaceError if unknown or
    ambiguous."""
    group, dot, key = name.partition(".")
    if dot:
        if group not in GROUPS:
            raise SpaceError(f"{name}: unknown group {group!r} (groups: {', '.join(GROUPS)})")
        if key not in group_defaults(group, kinematic, inner):
            known = ", ".join(group_defaults(group, kinematic, inner))
            raise SpaceError(f"{name}: {group} has no parameter {key!r} (known: {known})")
        return group, key
    found = [g for g in GROUPS if name in group_defaults(g, kinematic, inner)]
    if not found:
        listing = "; ".join(
            f"{g}: {', '.join(group_defaults(g, kinematic, inner))}" for g in GROUPS
        )
        raise SpaceError(f"unknown parameter {name!r} for inner {inner} ({listing})")
    if len(found) > 1:
        options = " or ".join(f"{g}.{name}" for g in found)
        raise SpaceError(f"parameter {name!r} is ambiguous: write {options}")
    return found[0], name


@dataclass(frozen=True)
class TuneParam:
    """One tuned parameter: ``group.key`` searched over [lo, hi] (log-uniformly if ``log``)."""

    group: str
    key: str
    lo: float
    hi: float
    log: bool
    default: float

    @property
    def name(self) -> str:
        return f"{self.group}.{self.key}"

    def from_unit(self, u: float) -> float:
        """The value at ``u`` in [0, 1] of the search range."""
        u = min(max(float(u), 0.0), 1.0)
        if self.log:
            return float(self.lo * (self.hi / self.lo) ** u)
        return float(self.lo + (self.hi - self.lo) * u)

    def to_unit(self, value: float) -> float:
        """Where ``value`` lies in the search range, clipped to [0, 1]."""
        if self.log:
            u = math.log(value / self.lo) / math.log(self.hi / self.lo) if value > 0 else 0.0
        else:
            u = (value - self.lo) / (self.hi - self.lo)
        return min(max(u, 0.0), 1.0)


def parse_range(text: str) -> tuple[str, float, float, bool]:
    """``NAME=LO:HI`` or ``NAME=LO:HI:log`` -> ``(name, lo, hi, log)``; SpaceError if malformed."""
    name, sep, rng = text.partition("=")
    name = name.strip()
    parts = [p.strip() for p in rng.split(":")]
    if not sep or not name or len(parts) not in (2, 3):
        raise SpaceError(f"--tune {text!r}: expected NAME=LO:HI or NAME=LO:HI:log")
    log = len(parts) == 3
    if log and parts[2] != "log":
        raise SpaceError(f"--tune {text!r}: the third field can only be 'log'")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise SpaceError(f"--tune {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SpaceError(f"--tune {text!r}: LO and HI must be finite")
    if lo >= hi:
        raise SpaceError(f"--tune {text!r}: LO must be less than HI (got {lo:g} >= {hi:g})")
    if log and lo <= 0.0:
        raise SpaceError(f"--tune {text!r}: a log range needs LO > 0")
    return name, lo, hi, log


def build_space(
    items: Sequence[str], kinematic: str, inner: str, fixed: Mapping[str, float] | None = None
) -> tuple[TuneParam, ...]:
    """The search space of ``--tune`` items, validated before any run: known names, no name
    twice, LO < HI, both ends (and the middle) accepted by the law. ``fixed`` (qualified
    names) are the values in use instead of the defaults (``--param`` and friends)."""
    if not items:
        raise SpaceError("nothing to tune: give at least one --tune NAME=LO:HI")
    out: list[TuneParam] = []
    seen: set[str] = set()
    for text in items:
        name, lo, hi, log = parse_range(text)
        try:
            group, key = qualify(name, kinematic, inner)
        except SpaceError as exc:
            raise SpaceError(f"--tune {text!r}: {exc}") from None
        if key in DISCRETE[group]:
            raise SpaceError(f"--tune {text!r}: {group}.{key} is a choice, not a quantity")
        if f"{group}.{key}" in seen:
            raise SpaceError(f"--tune {text!r}: {group}.{key} is tuned twice")
        seen.add(f"{group}.{key}")
        for value in (lo, 0.5 * (lo + hi), hi):
            try:
                check_value(group, key, value, kinematic, inner)
            except ValueError as exc:
                raise SpaceError(f"--tune {text!r}: {exc}") from None
        default = (fixed or {}).get(f"{group}.{key}")
        if default is None:
            default = group_defaults(group, kinematic, inner)[key]
        out.append(TuneParam(group, key, lo, hi, log, float(default)))
    return tuple(out)


def fixed_values(
    kinematic: str, inner: str, assignments: Mapping[str, Sequence[tuple[str, str]]]
) -> dict[str, float]:
    """Qualified values from ``{group: [(name, text), ...]}`` (``--param``, ``--loop-param``,
    ``--inner-param``), each checked by its law; SpaceError naming the option if not."""
    option = {"kinematic": "--param", "loop": "--loop-param", "inner": "--inner-param"}
    out: dict[str, float] = {}
    for group, pairs in assignments.items():
        known = group_defaults(group, kinematic, inner)
        for key, text in pairs:
            where = f"{option[group]} {key}={text}"
            if key not in known:
                raise SpaceError(f"{where}: unknown name (known: {', '.join(known)})")
            if group == "kinematic" and key == "singular" and text in kc.SINGULAR_MODES:
                value = float(kc.SINGULAR_MODES[text])
            else:
                try:
                    value = float(text)
                except ValueError:
                    raise SpaceError(f"{where}: {text!r} is not a number") from None
            try:
                check_value(group, key, value, kinematic, inner)
            except ValueError as exc:
                raise SpaceError(f"{where}: {exc}") from None
            out[f"{group}.{key}"] = value
    return out


# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class Case:
    """One full-loop run setting, names and numbers only (what a worker receives).

    ``trajectory`` is a trajectory name, a CSV file or a map (``lane``, ``FILE.map``, with
    ``:S1`` for the S1 -> T1 pair); ``disturbance`` overrides slots of the ``scenario``'s
    disturbance array (:data:`penps_sim.robot.dynamics.DIST_NAMES`); ``start_offset``
    (dx, dy, dtheta) is added to the start pose; ``seed`` seeds the sensor noise.
    """

    trajectory: str
    kinematic: str = "integrated"
    inner: str = "pidmc"
    backend: str = "equations"
    dt: float = 1e-3
    T: float | None = None
    speed: float = 0.5
    scenario: str = "none"
    disturbance: tuple[tuple[str, float], ...] = ()
    seed: int = 0
    start_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def label(self) -> str:
        """The trajectory, with ``T`` where it sets the duration (a named trajectory)."""
        from penps_sim.world.trajectories import BUILDERS

        named = self.trajectory in BUILDERS and self.T is not None
        return f"{self.trajectory} ({self.T:g} s)" if named else self.trajectory


@dataclass(frozen=True)
class Task:
    """One run to score: a case, the parameter values (qualified names) and the metric."""

    case: Case
    values: tuple[tuple[str, float], ...]
    metric: str = "ISE"
    penalty: float = DEFAULT_PENALTY


@dataclass(frozen=True)
class Outcome:
    """The score of one run: ``value`` (the metric, or the penalty when ``failed``) and the
    run's metrics (inf where it did not finish)."""

    value: float
    failed: bool
    status: str
    metrics: dict[str, float] = field(default_factory=dict)


_REFERENCES: dict[tuple[str, float, float | None, float], tuple[Any, Any, Any]] = {}


def _split_map(spec: str) -> tuple[str, tuple[str, str] | None]:
    """``lane:S1`` -> ("lane", ("S1", "T1")); a map name or file alone -> (spec, ("S", "T"))."""
    from penps_sim.world.maps import MAPS_DIR

    def is_map(name: str) -> bool:
        return name.endswith(".map") or (MAPS_DIR / f"{name}.map").exists()

    base, colon, pair = spec.rpartition(":")
    if colon and pair in ("S", "S1") and is_map(base):
        return base, ("S1", "T1") if pair == "S1" else ("S", "T")
    return spec, (("S", "T") if is_map(spec) else None)


def reference_for(
    spec: str, dt: float = 1e-3, T: float | None = None, speed: float = 0.5
) -> tuple[Any, tuple[float, float, float] | None, Any]:
    """``(reference, start pose or None, map or None)`` of a trajectory, map or CSV (cached per
    process); ValueError with the file and place when it cannot be read or planned. ``T`` is
    the duration of named trajectories; maps and CSV files keep their own."""
    key = (spec, float(dt), T, float(speed))
    with _BUILD_LOCK:
        hit = _REFERENCES.get(key)
        if hit is None:
            hit = _REFERENCES[key] = _build_reference(spec, dt, T, speed)
    return hit


def _build_reference(
    spec: str, dt: float, T: float | None, speed: float
) -> tuple[Any, tuple[float, float, float] | None, Any]:
    base, pair = _split_map(spec)
    if pair is not None:
        from penps_sim.world.maps import load_map, resolve_map
        from penps_sim.world.planner import plan

        gmap = load_map(resolve_map(base))
        planned = plan(gmap, pair, speed=speed, dt=dt)
        out: tuple[Any, Any, Any] = (planned.reference, planned.start_pose, gmap)
    else:
        from penps_sim.world.trajectories import BUILDERS, resolve

        named = spec in BUILDERS  # T sets a named trajectory's duration; a CSV has its own
        out = (resolve(spec, dt=dt, T=T if named else None), None, None)
    return out


def _split_values(values: Mapping[str, float]) -> dict[str, dict[str, float]]:
    groups: dict[str, dict[str, float]] = {g: {} for g in GROUPS}
    for name, value in values.items():
        group, _, key = name.partition(".")
        groups[group][key] = float(value)
    return groups


#: Per thread (a Dask worker runs tasks on several threads): the inner controllers in use.
_LOCAL = threading.local()
#: Compiling and loading a model, or planning a map, happens once per process at a time.
_BUILD_LOCK = threading.RLock()


def _configure(inner: str, channel: int, params: Mapping[str, float]) -> InnerKernel:
    """The inner controller of ``channel`` with ``params`` over its defaults, reset (one object
    per controller, channel and thread; the membrane model is compiled once per process)."""
    with _BUILD_LOCK:
        full = {**inner_defaults(inner), **params}
        objects: dict[tuple[str, int], InnerKernel] = _LOCAL.__dict__.setdefault("inner", {})
        kernel = objects.get((inner, channel))
        if kernel is None:
            kernel = make_inner(inner, **full)
            objects[(inner, channel)] = kernel
            return kernel
    owner = kernel.owner
    system = getattr(owner, "system", None)
    if system is not None:  # the membrane model (a compiled penps System)
        system.params.update(full)
    else:
        owner.params = {**owner.params, **full}
    owner.reset()
    return kernel


def run_case(case: Case, values: Mapping[str, float], record: bool = True) -> cl.LoopRun:
    """The full-loop run of ``case`` with the qualified parameter ``values``."""
    groups = _split_values(values)
    reference, start, _ = reference_for(case.trajectory, case.dt, case.T, case.speed)
    dist = dyn.disturbance_params(case.scenario, **dict(case.disturbance))
    pose = reference.initial_pose if start is None else start
    pose = tuple(float(p) + float(d) for p, d in zip(pose, case.start_offset, strict=True))
    iv = _configure(case.inner, 0, groups["inner"])
    iw = _configure(case.inner, 1, groups["inner"])
    return cl.run_loop(
        reference, case.inner, case.kinematic, backend=case.backend,
        kinematic_params=groups["kinematic"], shaping=groups["loop"], dist=dist,
        initial_pose=pose, seed=case.seed, inner_v=iv, inner_w=iw, record=record,
    )  # fmt: skip


def run_metrics(run: cl.LoopRun) -> dict[str, float]:
    """ISE, ITSE, IAE, ITAE of (xe, ye, the) plus the position errors of a run (inf if it did
    not finish)."""
    from penps_sim.loops.metrics import all_metrics

    if not run.ok:
        names = (*METRICS, "final_position_error", "max_position_error")
        return {n: math.inf for n in names}
    err = run.data[: run.n_valid, cl.C_XE : cl.C_THE + 1]
    m = all_metrics(err, run.reference.dt)
    out = {name: float(m[name.lower() + "_integral"]) for name in METRICS}
    out["final_position_error"] = float(run.metrics["final_position_error"])
    out["max_position_error"] = float(run.metrics["max_position_error"])
    return out


def score(task: Task) -> Outcome:
    """Run one task and score it (never raises for a failing run: it gets the penalty)."""
    n = 1
    try:
        run = run_case(task.case, dict(task.values))
        n = run.reference.n
        if run.ok:
            metrics = run_metrics(run)
            value = metrics[task.metric]
            if math.isfinite(value):
                return Outcome(min(value, task.penalty), False, "ok", metrics)
            status, k = "non-finite metric", n
        else:
            status = cl.STATUS_TEXT.get(run.status, str(run.status))
            k = run.n_valid
    except (ArithmeticError, RuntimeError, ValueError) as exc:
        status, k = f"error: {' '.join(str(exc).split())}", 0
    metrics = {m: math.inf for m in (*METRICS, "final_position_error", "max_position_error")}
    value = task.penalty * (2.0 - min(k, n) / n)
    return Outcome(value, True, f"penalty ({status})", metrics)


def score_batch(tasks: Sequence[Task]) -> list[Outcome]:
    """Score a batch of tasks in order: the function executors send to workers."""
    return [score(t) for t in tasks]


def values_dict(space: Sequence[TuneParam], x: Sequence[float]) -> dict[str, float]:
    """Qualified name -> value for a point ``x`` of the space (real values, not unit ones)."""
    return {p.name: float(v) for p, v in zip(space, x, strict=True)}


def warm(inner: str, kinematic: str = "integrated") -> None:
    """Compile (or load from the disk cache) the loop for ``inner`` in this process."""
    score(Task(Case("circle", kinematic, inner, T=0.01), ()))
