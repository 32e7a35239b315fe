"""Host samples computed by hand, against both engines.

The model is astbuild.host_model() (parameters gain = 2.5, lim = 3), one enzymatic
membrane with slots e_in, u, K = gain, E_T = 0 and three programs:

    P1  K * e_in                   -> 1|u            (plain: always applied)
    P2  max(E_T, 0, 1/(lim + 1))   -> 1|E_T          (plain: always applied; 1/(3+1) = 0.25)
    P3  u ^ 2          [E_T ->]    3|u + 1|E_T       (applied iff E_T > u, strictly)

    host: input e_in; output u; restore K; run until E_T > 0.5 max 4

Every value below is a short binary fraction, so the arithmetic is exact and the trace is
compared with ==. A step consumes what the applied programs read (K, e_in and E_T always;
u when P3 applies), then adds each program's shares in program order.
"""

from __future__ import annotations

import pytest
from astbuild import host_model

from penps.frontend.lower import lower
from penps.runtime import ENGINES, System

# rows: (state after the sample as {e_in, u, K, E_T}, output u, steps, halted)
SAMPLES = [
    # reset: e_in 0, u 0, K 2.5, E_T 0. Sample e_in = 0.1 (restore K = 2.5):
    #  step 1: P1 = 2.5 * 0.1 = 0.25 (0.2500000000000000139 rounds to 0.25), P2 = max(0, 0,
    #          0.25) = 0.25, P3 off (0 > 0 fails). u = 0 + 0.25; E_T = 0 + 0.25; K = e_in = 0.
    #  step 2: P1 = 0 * 0 = 0, P2 = 0.25, P3 off: E_T = 0.25 is not > u = 0.25 (equal).
    #          u = 0.25 + 0 = 0.25, E_T = 0.25. Steps 3 and 4 the same; 0.25 > 0.5 never.
    (0.1, {"e_in": 0.0, "u": 0.25, "K": 0.0, "E_T": 0.25}, 0.25, 4, False),
    # e_in = 2.0, K restored to 2.5: P1 = 5, P2 = 0.25, P3 off (0.25 > 0.25 fails):
    #  u = 0.25 + 5 = 5.25; then P1 = 0 and P3 stays off (0.25 > 5.25 fails).
    (2.0, {"e_in": 0.0, "u": 5.25, "K": 0.0, "E_T": 0.25}, 5.25, 4, False),
]
AFTER_RESET = [
    # reset, then e_in = -0.4:
    #  step 1: P1 = 2.5 * -0.4 = -1 (exact after rounding), P2 = 0.25, P3 off (0 > 0 fails).
    #          u = -1, E_T = 0.25.
    #  step 2: P1 = 0, P2 = max(0.25, 0, 0.25) = 0.25, P3 ON (0.25 > -1): F = (-1)^2 = 1,
    #          shares 3/4 -> u, 1/4 -> E_T. u consumed: u = 0 + 0 + 0.75; E_T = 0 + 0.25 +
    #          0.25 = 0.5. 0.5 > 0.5 fails.
    #  steps 3, 4: P2 = max(0.5, 0, 0.25) = 0.5, P3 off (0.5 > 0.75 fails): unchanged.
    (-0.4, {"e_in": 0.0, "u": 0.75, "K": 0.0, "E_T": 0.5}, 0.75, 4, False),
    # e_in = -0.4 again (K restored; u 0.75 and E_T 0.5 carry over):
    #  step 1: P1 = -1, P2 = 0.5, P3 off (0.5 > 0.75 fails). u = 0.75 - 1 = -0.25, E_T = 0.5.
    #  step 2: P1 = 0, P2 = 0.5, P3 ON (0.5 > -0.25): F = 0.0625, u gets 0.75 * 0.0625 =
    #          0.046875, E_T gets 0.25 * 0.0625 = 0.015625. u = 0.046875, E_T = 0.515625.
    #          0.515625 > 0.5: halted after 2 steps.
    (-0.4, {"e_in": 0.0, "u": 0.046875, "K": 0.0, "E_T": 0.515625}, 0.046875, 2, True),
]


@pytest.mark.parametrize("engine", ENGINES)
def test_host_model_samples_match_the_hand_computed_trace(engine: str) -> None:
    s = System(lower(host_model(), "", "<test>"), engine)
    for rows in (SAMPLES, AFTER_RESET):
        s.reset()
        for e_in, state, out, steps, halted in rows:
            assert s.sample([e_in]).tolist() == [out], e_in
            assert s.values() == state
            assert (s.last_steps, s.halted) == (steps, halted)
    # the last step's productions: P1 = 0, P2 = 0.5, P3 = 0.0625; then the halting value
    assert s.workspace.tolist() == [0.0, 0.5, 0.0625, 1.0]
