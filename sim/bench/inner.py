"""``penps sim bench``: the per-sample cost of PIDMC as a membrane model and as plain numba.

Three ways to run the same controller law on the same error sequence:
- ``enps``: the compiled ``models/pidmc.penps`` (its ``sample``: restore, inputs, every step
  until E_T fires, outputs), called from a jitted host loop;
- ``handwritten``: :func:`penps_sim.control.inner.pidmc_sample`, from the same jitted loop;
- ``interp``: the reference interpreter running the model, from a Python loop.
The loop also computes the errors' differences and accumulates u, as a host would; ``null_ns``
is that loop with a do-nothing controller (the host's own share). Figures are the best of
``--repeat`` runs, in ns per controller sample.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit
from penps_sim.control.inner import PIDMC, PIDMCEnps
from penps_sim.control.kernels import specialise

from penps.kernel import Kernel, new_ibuf


@njit(cache=True)
def _null_sample(buf, ibuf, inputs, outputs) -> int:
    outputs[0] = inputs[0]
    return 1


def host_loop(sample, buf: np.ndarray, ibuf: np.ndarray, errors: np.ndarray) -> float:
    """Feed ``errors`` (with their differences) to one controller; returns the sum of u."""
    return run_host_loop(sample, buf, ibuf, errors)[0]


def run_host_loop(
    sample, buf: np.ndarray, ibuf: np.ndarray, errors: np.ndarray
) -> tuple[float, int]:
    """Feed ``errors`` to one controller as the robot's host does (inputs e, de, dde); returns
    (sum of u, steps run), or (nan, -1) at the first failed sample."""
    acc, steps = specialise(_host_loop, {"sample": sample})(buf, ibuf, errors)
    return float(acc), int(steps)


# specialised per controller (penps_sim.control.kernels.specialise)
@njit(cache=True, inline="always")
def _host_loop(sample, buf, ibuf, errors):
    inp = np.zeros(3)
    out = np.zeros(1)
    acc = 0.0
    steps = 0
    e1 = 0.0
    de1 = 0.0
    for k in range(errors.shape[0]):
        e = errors[k]
        de = e - e1
        inp[0] = e
        inp[1] = de
        inp[2] = de - de1
        ran = sample(buf, ibuf, inp, out)
        if ran < 0:
            return np.nan, -1
        acc += out[0]
        steps += ran
        e1 = e
        de1 = de
    return acc, steps


def error_sequence(n: int, seed: int = 0) -> np.ndarray:
    """A bounded, loop-like error signal: decaying steps plus a sinusoid and noise."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    steps = np.repeat(rng.uniform(-1.0, 1.0, n // 500 + 1), 500)[:n] * np.exp(-(k % 500) / 60.0)
    return steps + 0.05 * np.sin(0.01 * k) + 0.002 * rng.standard_normal(n)


def _best_ns(fn, repeat: int, n: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e9


def time_kernel(kernel: Kernel, reset, errors: np.ndarray, repeat: int) -> float:
    """ns per controller sample of ``kernel`` fed ``errors`` by the jitted host loop (best of
    ``repeat`` runs, each after ``reset()``; compiled outside the timing). ``penps sim bench``
    and ``penps sim bench-loop`` both measure a sample this way."""
    fn, buf, ibuf = kernel.sample, kernel.buf, kernel.ibuf
    host_loop(fn, buf, ibuf, errors[:10])  # compile outside the timing

    def go():
        reset()
        host_loop(fn, buf, ibuf, errors)

    return _best_ns(go, repeat, errors.shape[0])


def run_bench(samples: int = 200_000, interp_samples: int = 300, repeat: int = 5) -> dict:
    """The figures of ``penps sim bench`` as a dict."""
    errors = error_sequence(samples)
    enps = PIDMCEnps()
    hand = PIDMC()
    null_buf, null_ibuf = np.zeros(1), new_ibuf()

    def timed(kernel, reset):
        return time_kernel(kernel, reset, errors, repeat)

    null_ns = timed(Kernel(_null_sample, null_buf, null_ibuf), lambda: None)
    enps_ns = timed(enps.kernel, enps.reset)
    hand_ns = timed(hand.kernel, hand.reset)
    steps = int(enps.system.last_steps)
    # the same inputs give the same outputs (a cheap guard that the figures compare like with like)
    enps.reset()
    hand.reset()
    ke, kh = enps.kernel, hand.kernel
    same = host_loop(ke.sample, ke.buf, ke.ibuf, errors[:5000]) == host_loop(
        kh.sample, kh.buf, kh.ibuf, errors[:5000]
    )

    interp = PIDMCEnps(engine="interp")
    rows = np.stack([errors, np.diff(errors, prepend=0.0), np.zeros(samples)], axis=1)
    rows[:, 2] = np.diff(rows[:, 1], prepend=0.0)

    def go_interp():
        interp.reset()
        for row in rows[:interp_samples]:
            interp.sample(*row)

    interp_ns = _best_ns(go_interp, max(1, min(repeat, 3)), interp_samples)
    n_prog = len(enps.system.ir.programs)
    return {
        "enps_ns_per_sample": enps_ns,
        "handwritten_ns_per_sample": hand_ns,
        "interp_ns_per_sample": interp_ns,
        "null_ns_per_sample": null_ns,
        "steps_per_sample": steps,
        "programs": n_prog,
        "enps_over_handwritten": enps_ns / hand_ns,
        "interp_over_enps": interp_ns / enps_ns,
        "enps_ns_per_program_step": enps_ns / (steps * n_prog),
        "outputs_identical": bool(same),
        "samples": samples,
        "interp_samples": interp_samples,
    }


def format_report(r: dict) -> str:
    """The figures as a small table."""
    target = "meets" if r["enps_over_handwritten"] <= 5.0 else "misses"
    return "\n".join(
        [
            f"PIDMC per controller sample (best of runs; {r['samples']} samples, jitted loop)",
            f"  compiled membrane model   {r['enps_ns_per_sample']:10.1f} ns   "
            f"({r['steps_per_sample']} steps x {r['programs']} programs, "
            f"{r['enps_ns_per_program_step']:.2f} ns per program-step)",
            f"  hand-written numba        {r['handwritten_ns_per_sample']:10.1f} ns",
            f"  interpreter (Python loop) {r['interp_ns_per_sample']:10.1f} ns   "
            f"({r['interp_samples']} samples)",
            f"  host loop alone           {r['null_ns_per_sample']:10.1f} ns",
            f"  ratios: membrane / hand-written = {r['enps_over_handwritten']:.1f}x "
            f"({target} the 5x target); interpreter / membrane = {r['interp_over_enps']:.0f}x",
            f"  outputs identical: {r['outputs_identical']}",
            "  What limits it: a synchronous ENPS step evaluates every program's gate (the min",
            "  over what F reads) and bookkeeping (consume, distribute, workspace) each step, so",
            "  the cost is steps x programs; the law itself is ~20 flops.",
        ]
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand."""
    p = subparsers.add_parser(
        "bench",
        help="per-sample cost of PIDMC: compiled membrane model, hand-written, interpreter",
        description="Time the compiled models/pidmc.penps, the hand-written numba PIDMC and "
        "the interpreter on the same error sequence, per controller sample.",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--samples", type=int, default=200_000, help="samples per timed run")
    p.add_argument("--interp-samples", type=int, default=300, help="samples for the interpreter")
    p.add_argument("--repeat", type=int, default=5, help="timed runs (the best is kept)")
    p.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    """Run the ``bench`` subcommand."""
    from penps_sim.cli.main import CliError

    for name in ("samples", "interp_samples", "repeat"):
        if getattr(args, name) < 1:
            raise CliError(f"--{name.replace('_', '-')} must be >= 1")
    r = run_bench(args.samples, args.interp_samples, args.repeat)
    print(json.dumps(r, indent=2) if args.json else format_report(r))
    return 0
