"""``penps bench FILE --instances N``: an ensemble's cost per instance against one instance.

The ensemble is N copies of the model with the same parameters and seed, so each instance
does exactly the single run's work; the single run is timed on the same steps from the same
start. Figures are the best of a few alternating rounds (the machine may be shared): steps
with all of numba's threads, steps with one thread, and, for a model with a host block, host
samples through :meth:`penps.ensemble.Ensemble.sample`. Beside them, the load average and
the cores' worth of CPU time the threads got (CPU time over wall time): other work on a
shared machine takes cores from the threads, and these say how much.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np

from ..ensemble import InstanceError
from .benchscale import ns_per_step

#: Seconds each figure is measured for, per round.
SECONDS = 0.3
ROUNDS = 3


def _steps_cost(ens: Any, chunk: int, budget: float) -> tuple[float, float]:
    """ns per instance-step of ``ens.step(chunk)``, the states put back to their initial
    values between calls (not timed), as :func:`penps.cli.benchscale.ns_per_step` does; and the
    cores' worth of CPU time the process got meanwhile (CPU time over wall time)."""
    total, spent, cpu = 0, 0.0, 0.0
    while spent < budget or not total:
        ens.state[:] = ens.initial
        c0, t0 = time.process_time(), time.perf_counter()
        ens.step(chunk)
        spent += time.perf_counter() - t0
        cpu += time.process_time() - c0
        total += chunk * ens.n
    return spent / total * 1e9, cpu / spent


def _samples_cost(ens: Any, inputs: list[np.ndarray], budget: float) -> float:
    """ns per instance-sample of ``ens.sample`` called from Python on the given inputs."""
    total, spent, k = 0, 0.0, 0
    while spent < budget or not total:
        t0 = time.perf_counter()
        ens.sample(inputs[k % len(inputs)])
        spent += time.perf_counter() - t0
        total += ens.n
        k += 1
    return spent / total * 1e9


def measure(
    model: Any, single: Any, n: int, clean: int, seconds: float | None = None
) -> dict[str, Any]:
    """The figures for an ensemble of ``n`` instances of ``model`` against the compiled
    ``single`` system (its engine and seed), which runs ``clean`` steps without an error;
    each measured for ``seconds`` (default :data:`SECONDS`) in each of :data:`ROUNDS`."""
    import numba

    seconds = SECONDS if seconds is None else seconds
    n_progs = max(1, len(model.ir.programs))
    # about 10^8 program-steps per call of the ensemble, at most 10^6 steps per instance
    per = max(1, min(clean, 1_000_000, 100_000_000 // (n_progs * n)))
    number = "float" if single.number is None else single.number.name  # as the single run
    ens = model.compile(
        engine=single.engine, instances=n, seed=np.full(n, single.seed), number=number
    )
    threads = ens.threads
    host = model.ir.host is not None
    rng = np.random.default_rng(0)
    inputs = [rng.normal(scale=0.1, size=(n, len(ens.inputs))) for _ in range(8)]
    _steps_cost(ens, 1, 0.0)  # the drivers' first calls
    best = dict.fromkeys(("single", "batch", "batch1", "sample"), math.inf)
    cores = 0.0  # (with the best 2-thread figure)
    sampled = host
    for _ in range(ROUNDS):
        single.reset()
        best["single"] = min(best["single"], ns_per_step(single, per, seconds))
        ns, got = _steps_cost(ens, per, seconds)
        if ns < best["batch"]:
            best["batch"], cores = ns, got
        if threads > 1:
            numba.set_num_threads(1)
            try:
                best["batch1"] = min(best["batch1"], _steps_cost(ens, per, seconds)[0])
            finally:
                numba.set_num_threads(threads)
        if sampled:
            ens.reset()
            try:
                best["sample"] = min(best["sample"], _samples_cost(ens, inputs, seconds))
            except InstanceError:  # the inputs drove the model into a fault: no figure
                sampled = False
    if threads == 1:
        best["batch1"] = best["batch"]
    try:
        load: float | None = round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        load = None
    out: dict[str, Any] = {
        "instances": n,
        "threads": threads,
        "steps_per_instance_call": per,
        "single_ns_per_instance_step": best["single"],
        "batch_ns_per_instance_step": best["batch"],
        "batch_over_single": best["batch"] / best["single"],
        "batch_cores_used": round(cores, 2),
        "batch_ns_per_instance_step_1_thread": best["batch1"],
        "batch_over_single_1_thread": best["batch1"] / best["single"],
    }
    if sampled:
        out["batch_ns_per_instance_sample"] = best["sample"]
    out["cores"] = os.cpu_count()
    out["load_average"] = load
    return out


def text(r: dict[str, Any], single_sample_ns: float | None = None) -> list[str]:
    """The lines ``penps bench --instances`` prints for the figures ``r`` of :func:`measure`
    (``single_sample_ns``: one instance's sample cost, for the ratio)."""
    threads = r["threads"]
    lines = [
        f"ensemble     {r['batch_ns_per_instance_step']:12.2f} ns per instance-step "
        f"({r['instances']} instances on {threads} thread{'s' * (threads != 1)}, "
        f"{r['steps_per_instance_call']} steps each per call): {r['batch_over_single']:.2f}x "
        f"one instance ({r['single_ns_per_instance_step']:.2f} ns/step on the same steps); "
        f"its threads got {r['batch_cores_used']:.2f} cores' worth of CPU time",
        f"  1 thread   {r['batch_ns_per_instance_step_1_thread']:12.2f} ns per instance-step: "
        f"{r['batch_over_single_1_thread']:.2f}x one instance",
    ]
    if "batch_ns_per_instance_sample" in r:
        ratio = ""
        if single_sample_ns:
            ratio = f": {r['batch_ns_per_instance_sample'] / single_sample_ns:.2f}x one instance"
        lines.append(
            f"  samples    {r['batch_ns_per_instance_sample']:12.2f} ns per instance-sample "
            f"(Ensemble.sample from Python){ratio}"
        )
    if r["load_average"] is not None:
        lines.append(f"  (load average {r['load_average']} on {r['cores']} cores when measured)")
    return lines
