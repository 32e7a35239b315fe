"""Record PeP's own traces of the deterministic .pep fixtures, as data for test_pep_recorded.

Run once, with PeP (https://github.com/andrei91ro/pep) checked out somewhere:

    python tests/record_pep_traces.py /path/to/pep/pep.py

It imports PeP's pep.py, runs each deterministic fixture for STEPS steps through PeP's
``readInputFile`` / ``runSimulationStep`` and writes, per fixture,
``tests/fixtures/pep/traces/<name>.json``: the fixture's sha256, PeP's commit if known, and
every variable's and enzyme's value at steps 0..STEPS as PeP computed them. Nothing of
PeP is copied into this repository; only its outputs are.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import logging
import subprocess
import sys
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from test_pep_recorded import CASES  # noqa: E402  (the deterministic fixtures)

TRACES = HERE / "fixtures" / "pep" / "traces"
STEPS = 10


def load_pep(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("pep_reference", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def commit_of(path: Path) -> str | None:
    out = subprocess.run(
        ["git", "-C", str(path.parent), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip() or None


def record(pep: ModuleType, fixture: Path) -> dict[str, object]:
    """PeP's values, one row per step, one column per variable and enzyme in PeP's order
    (its ``variables`` then ``enzymes``: the order penps lays them out; names may repeat
    across membranes, so columns go by place, not by name)."""
    system = pep.readInputFile(str(fixture))
    objects = list(system.variables) + list(system.enzymes)
    rows: list[list[float]] = []
    doc: dict[str, object] = {
        "fixture": fixture.name,
        "steps": STEPS,
        "names": [str(o.name) for o in objects],
        "rows": rows,
    }
    for step in range(STEPS + 1):
        if step:
            try:
                system.runSimulationStep()
            except ArithmeticError as e:  # PeP stops; so must penps, at the same step
                doc["steps"] = step - 1
                doc["error"] = {"step": step, "kind": type(e).__name__, "message": str(e)}
                break
        rows.append([float(o.value) for o in objects])
    return doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pep_py", type=Path, help="PeP's pep.py")
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)  # PeP logs every step
    pep = load_pep(args.pep_py)
    commit = commit_of(args.pep_py)
    TRACES.mkdir(exist_ok=True)
    wanted = {f"{p.stem}.json" for p in CASES}
    for old in TRACES.glob("*.json"):
        if old.name not in wanted:  # its fixture is gone, or no longer deterministic
            old.unlink()
            print(f"removed {old.relative_to(HERE.parent)}")
    for fixture in CASES:
        doc = record(pep, fixture)
        doc["fixture_sha256"] = hashlib.sha256(fixture.read_bytes()).hexdigest()
        doc["pep_commit"] = commit
        doc["python"] = ".".join(map(str, sys.version_info[:3]))
        out = TRACES / f"{fixture.stem}.json"
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        tmp.replace(out)
        print(f"{out.relative_to(HERE.parent)}: {len(doc['names'])} values")  # type: ignore[arg-type]
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
