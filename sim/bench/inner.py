"""``penps sim bench``: the per-sample cost of PIDMC as a membrane model and as plain numba.

Three ways to run the same controller law on the same error sequence:
- ``enps``: the compiled ``models/pidmc.penps`` (its ``sample``: restore, inputs, every step
  until E_T fires, outputs), called from a jitted host loop;
- ``handwritten``: :func:`penps_sim.control.inner.pidmc_sample`, from the same jitted loop;
- ``interp``: the reference interpreter running the model, from a Python loop;
- ``c``: the model through the C back end (``penps compile --emit c``), built with the system
  ``cc -std=c99 -O2 -ffp-contract=off`` and driven by the same host loop written in C (left
  out when there is no C compiler).
The loop also computes the errors' differences and accumulates u, as a host would; ``null_ns``
is that loop with a do-nothing controller (the host's own share). Figures are the best of
``--repeat`` runs, in ns per controller sample.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numba import njit

from penps.kernel import Kernel, new_ibuf
from penps_sim.control.inner import PIDMC, PIDMCEnps
from penps_sim.control.kernels import specialise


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


_C_HOST_LOOP = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "@NAME@.h"

/* The host loop of sim.bench in C: e, de, dde in, u out, summed; best of REPEAT runs. */
static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv)
{
    FILE *f;
    long n, k;
    int r, repeat;
    double *err, best = 1e300, acc = 0.0;
    unsigned long long steps = 0;
    if (argc != 3 || (f = fopen(argv[1], "rb")) == NULL) return 2;
    repeat = atoi(argv[2]);
    fseek(f, 0, SEEK_END);
    n = ftell(f) / (long)sizeof(double);
    fseek(f, 0, SEEK_SET);
    err = malloc((size_t)n * sizeof *err);
    if (err == NULL || fread(err, sizeof *err, (size_t)n, f) != (size_t)n) return 2;
    for (r = 0; r < repeat; r++) {
        @NAME@_state s;
        double in[3], out[1], e1 = 0.0, de1 = 0.0, t0;
        if (@NAME@_init(&s, NULL, 0) != 0) return 1;
        acc = 0.0;
        steps = 0;
        t0 = now();
        for (k = 0; k < n; k++) {
            const double e = err[k], de = e - e1;
            int ran;
            in[0] = e;
            in[1] = de;
            in[2] = de - de1;
            ran = @NAME@_sample(&s, in, out);
            if (ran < 0) return 1;
            acc += out[0];
            steps += (unsigned long long)ran;
            e1 = e;
            de1 = de;
        }
        t0 = now() - t0;
        if (t0 < best) best = t0;
    }
    printf("%.17g %a %llu\n", best / (double)n * 1e9, acc, steps);
    return 0;
}
"""


def time_c_sample(errors: np.ndarray, repeat: int) -> tuple[float, float] | None:
    """ns per PIDMC sample through the C back end, and the sum of u (as the jitted host loop
    sums it); None without a C compiler. Built with ``cc -std=c99 -O2 -ffp-contract=off``."""
    import shutil
    import tempfile

    from penps.codegen import c as cbackend

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    files = cbackend.generate(PIDMCEnps().system.ir)
    with tempfile.TemporaryDirectory(prefix="penps-cbench-") as tmp:
        exe = _build_host_loop(cc, files, _C_HOST_LOOP, tmp, ["-ffp-contract=off"])
        ns, acc, _ = _run_host_loop(exe, _write_errors(errors, tmp), repeat)
    return ns, acc


def _build_host_loop(cc: str, files: Any, loop_text: str, folder: str, flags: list[str]) -> str:
    """Write the C back end's ``files`` and the host loop ``loop_text`` (``@NAME@``: the
    model's name) into ``folder`` and build them (``cc -std=c99 -O2 flags``): the program."""
    import os
    import subprocess

    from penps.codegen import c as cbackend

    cbackend.write(files, folder)
    loop = os.path.join(folder, "host_loop.c")
    with open(loop, "w", encoding="utf-8") as f:
        f.write(loop_text.replace("@NAME@", files.name))
    exe = os.path.join(folder, "host_loop")
    src = os.path.join(folder, f"{files.name}.c")
    cmd = [cc, "-std=c99", "-O2", *flags, src, loop, "-lm", "-o", exe]
    subprocess.run(cmd, check=True, capture_output=True)
    return exe


def _write_errors(errors: np.ndarray, folder: str) -> str:
    """The error sequence as the host loop reads it (raw doubles), in ``folder``."""
    import os

    data = os.path.join(folder, "errors.bin")
    np.ascontiguousarray(errors, dtype=np.float64).tofile(data)
    return data


def _run_host_loop(exe: str, data: str, repeat: int) -> tuple[float, float, int]:
    """One run of a built host loop: ns per sample, the sum of u, the steps in all."""
    import subprocess

    done = subprocess.run([exe, data, str(repeat)], capture_output=True, text=True, check=True)
    ns, acc, steps = done.stdout.split()
    return float(ns), float.fromhex(acc), int(steps)


def _fixed_loop() -> str:
    """The host loop above for the fixed-point C: the host's doubles rounded into the format
    (llrint: nearest, ties to even) on the way in, u back to a double on the way out."""
    text = _C_HOST_LOOP
    for old, new in (
        ("#include <stdio.h>", "#include <math.h>\n#include <stdio.h>"),
        (
            "    unsigned long long steps = 0;",
            "    unsigned long long steps = 0;\n    const double scale = "
            "ldexp(1.0, @NAME@_FRAC_BITS), inv = ldexp(1.0, -@NAME@_FRAC_BITS);",
        ),
        (
            "double in[3], out[1], e1 = 0.0,",
            "int64_t in[3], out[1];\n        double e1 = 0.0,",
        ),
        ("in[0] = e;", "in[0] = (int64_t)llrint(e * scale);"),
        ("in[1] = de;", "in[1] = (int64_t)llrint(de * scale);"),
        ("in[2] = de - de1;", "in[2] = (int64_t)llrint((de - de1) * scale);"),
        ("acc += out[0];", "acc += (double)out[0] * inv;"),
    ):
        assert old in text, old
        text = text.replace(old, new)
    return text


#: PIDMC's parameters in fixed point: its enzyme level 1e300 fits no format
FIXED_PARAMS = {"big": 1000.0, "w_floor": -1000.0}


def time_c_fixed(errors: np.ndarray, repeat: int, number: str) -> dict | None:
    """ns per PIDMC sample through the C back end in fixed point (``number``) and in doubles,
    both with :data:`FIXED_PARAMS` and the general host sample (the fixed-point C has no
    specialised one), built alike (``cc -std=c99 -O2``, the double one also
    ``-ffp-contract=off``) and timed alternately; None without a C compiler."""
    import os
    import shutil
    import tempfile

    from penps.codegen import c as cbackend
    from penps.codegen import c_fixed
    from penps.fixed import parse_number

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    fmt = parse_number(number)
    assert fmt is not None
    ir = PIDMCEnps().system.ir
    out: dict = {"c_fixed_number": number}
    with tempfile.TemporaryDirectory(prefix="penps-cbench-") as tmp:
        data = _write_errors(errors, tmp)
        exes = {}
        for kind, files, loop_text, flags in (
            (
                "double",
                cbackend.generate(ir, specialised=False, params=FIXED_PARAMS),
                _C_HOST_LOOP,
                ["-ffp-contract=off"],
            ),
            ("fixed", c_fixed.generate(ir, fmt, params=FIXED_PARAMS), _fixed_loop(), []),
        ):
            exes[kind] = _build_host_loop(cc, files, loop_text, os.path.join(tmp, kind), flags)
        best: dict[str, float] = {}
        for _ in range(3):  # alternately, the best of each
            for kind, exe in exes.items():
                ns, acc, steps = _run_host_loop(exe, data, repeat)
                best[kind] = min(best.get(kind, float("inf")), ns)
                out[f"c_{kind}_sum_u"] = acc
                out[f"c_{kind}_steps"] = steps
    out["c_double_ns_per_sample"] = best["double"]
    out["c_fixed_ns_per_sample"] = best["fixed"]
    out["c_fixed_over_double"] = best["fixed"] / best["double"]
    return out


def format_c_fixed(r: dict | None) -> str:
    if r is None:
        return "C back end in fixed point: (no C compiler)"
    return "\n".join(
        [
            "PIDMC through the C back end, big = 1000, w_floor = -1000, the general sample",
            "(best of runs, alternately)",
            f"  C, doubles                {r['c_double_ns_per_sample']:10.1f} ns   "
            f"({r['c_double_steps']} steps in all, sum of u {r['c_double_sum_u']:.6g})",
            f"  C, {r['c_fixed_number']:<22s} {r['c_fixed_ns_per_sample']:10.1f} ns   "
            f"({r['c_fixed_steps']} steps in all, sum of u {r['c_fixed_sum_u']:.6g})",
            f"  fixed / double = {r['c_fixed_over_double']:.2f}x",
        ]
    )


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
    enps.reset()
    c = time_c_sample(errors, repeat)
    c_same = c is not None and c[1] == host_loop(ke.sample, ke.buf, ke.ibuf, errors)
    return {
        "c_ns_per_sample": None if c is None else c[0],
        "c_over_handwritten": None if c is None else c[0] / hand_ns,
        "c_outputs_identical": c_same,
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


#: The target of the membrane model's sample against the hand-written law (both back ends).
TARGET = 1.5


def format_report(r: dict) -> str:
    """The figures as a small table."""
    target = "meets" if r["enps_over_handwritten"] <= TARGET else "misses"
    return "\n".join(
        [
            f"PIDMC per controller sample (best of runs; {r['samples']} samples, jitted loop)",
            f"  compiled membrane model   {r['enps_ns_per_sample']:10.1f} ns   "
            f"({r['steps_per_sample']} steps x {r['programs']} programs, "
            f"{r['enps_ns_per_program_step']:.2f} ns per program-step)",
            f"  hand-written numba        {r['handwritten_ns_per_sample']:10.1f} ns",
            (
                "  C back end (cc -O2)       (no C compiler)"
                if r["c_ns_per_sample"] is None
                else f"  C back end (cc -O2)       {r['c_ns_per_sample']:10.1f} ns   "
                f"({r['c_over_handwritten']:.2f}x hand-written; same sum of u: "
                f"{r['c_outputs_identical']})"
            ),
            f"  interpreter (Python loop) {r['interp_ns_per_sample']:10.1f} ns   "
            f"({r['interp_samples']} samples)",
            f"  host loop alone           {r['null_ns_per_sample']:10.1f} ns",
            f"  ratios: membrane / hand-written = {r['enps_over_handwritten']:.2f}x "
            f"({target} the {TARGET:g}x target); interpreter / membrane = "
            f"{r['interp_over_enps']:.0f}x",
            f"  outputs identical: {r['outputs_identical']}",
            "  What remains above the law (the specialised sample, penps.codegen.specialise):",
            "  the guards on what it assumes, the workspace (each program's last value), the",
            "  finiteness checks; the law itself is ~20 flops.",
        ]
    )
