"""penps against traces that PeP itself computed (recorded once, checked in as data).

PeP is not installable, so CI cannot run it; tests/record_pep_traces.py ran the real PeP on
every deterministic .pep fixture and wrote what PeP computed to tests/fixtures/pep/traces/
(see the README there). Here penps's reference interpreter must give the same values step
by step, and fail where PeP failed, with the matching kind of error.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from test_pep_reference import deterministic

from penps.engines.interp import PenpsRuntimeError
from penps.frontend import pep
from penps.frontend.lower import lower
from penps.runtime import System

FIXTURES = Path(__file__).parent / "fixtures" / "pep"
TRACES = FIXTURES / "traces"
#: the valid fixtures without a random choice (PeP draws from Python's random, penps not)
CASES = [
    p
    for p in sorted(FIXTURES.glob("*.pep"))
    if not p.name.endswith("_invalid.pep") and deterministic(pep.parse(p.read_text(), p.name))
]
RECORDED = sorted(TRACES.glob("*.json"))
# Python's exception in PeP -> penps's runtime error text
KINDS = {"ZeroDivisionError": "division by zero", "ValueError": "domain error"}


def test_recordings_cover_the_fixtures() -> None:
    # a recording whose fixture is gone (or became random) is stale; a fixture added since
    # the last recording is reported by the skip below until its trace is recorded
    stale = sorted({p.stem for p in RECORDED} - {p.stem for p in CASES})
    assert not stale, f"PeP traces left over for {stale}: rerun tests/record_pep_traces.py"
    assert len(RECORDED) >= 30


@pytest.mark.parametrize("fixture", CASES, ids=lambda p: p.stem)
def test_trace_equals_the_recorded_pep_trace(fixture: Path) -> None:
    path = TRACES / f"{fixture.stem}.json"
    if not path.exists():  # a fixture added since the last recording
        pytest.skip(
            f"no PeP trace of {fixture.name} yet: run "
            "`python tests/record_pep_traces.py /path/to/pep/pep.py`"
        )
    doc = json.loads(path.read_text())
    assert doc["fixture"] == fixture.name
    text = fixture.read_text()
    digest = hashlib.sha256(fixture.read_bytes()).hexdigest()
    assert digest == doc["fixture_sha256"], (
        f"{fixture.name} changed since PeP's trace was recorded: rerun tests/record_pep_traces.py"
    )
    s = System(lower(pep.parse(text, fixture.name), text, fixture.name), "interp")
    # the same values in the same places; penps qualifies a name that several membranes
    # declare with its membrane (`m1.x` for PeP's `x`)
    assert len(doc["names"]) == len(s.names)
    for ours, theirs in zip(s.names, doc["names"], strict=True):
        assert ours == theirs or ours.endswith("." + theirs), (ours, theirs)
    for step in range(doc["steps"] + 1):
        if step:
            s.step()
        # bit for bit: PeP evaluates the same operations on Python floats in the same
        # order (penps's lowering of PeP's ^ and ~ keeps PeP's grouping)
        assert s.state.tolist() == doc["rows"][step], step
    if "error" in doc:
        with pytest.raises(PenpsRuntimeError) as info:
            s.step()
        assert info.value.step == doc["error"]["step"]
        assert info.value.detail.startswith(KINDS[doc["error"]["kind"]])
