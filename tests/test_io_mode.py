"""``penps run FILE --inputs IN.csv``: IO mode, one host sample per CSV row."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PENPS = shutil.which("penps") or str(Path(sys.executable).parent / "penps")
ROOT = Path(__file__).resolve().parent.parent
HOSTED = """system H {
    membrane m parallel {
        var u = 0, v = 1, acc = 0;
        u * v -> 1|acc;
        v -> 1|v;
    }
    host { input v, u; output acc; run 2; }
}
"""


def run(tmp: Path, model: str, csv: str, *extra: str) -> subprocess.CompletedProcess[str]:
    (tmp / "h.penps").write_text(model)
    (tmp / "in.csv").write_text(csv)
    args = [PENPS, "run", str(tmp / "h.penps"), "--inputs", str(tmp / "in.csv"), "--csv", "-"]
    return subprocess.run([*args, "--engine", "interp", *extra], capture_output=True, text=True)


def test_one_sample_per_row_columns_by_name(tmp_path: Path) -> None:
    done = run(tmp_path, HOSTED, "u,v\n2,3\n1,0.5\n")
    assert done.returncode == 0, done.stderr
    # a sample is 2 steps: u*v goes to acc in step 1 (u, v consumed... v sends to itself)
    # row 1: u=2, v=3: step 1 acc += 6, u -> 0, v stays 3; step 2 acc += 0*3
    # row 2: u=1, v=0.5: acc += 0.5
    assert done.stdout == "step,acc\n0,0.0\n1,6.0\n2,6.5\n"


@pytest.mark.parametrize(
    "csv, says",
    [
        ("u\n1\n", "in.csv:1: no column `v`"),
        ("u,v,w\n1,2,3\n", "in.csv:1: column `w` is not an input"),
        ("u,v\n1,2\n1,x\n", "in.csv:3: `x` in column `v` is not a number"),
        ("u,v\n1,2\n1\n", "in.csv:3: 1 values, the header has 2"),
    ],
)
def test_a_bad_inputs_file_is_one_line(tmp_path: Path, csv: str, says: str) -> None:
    done = run(tmp_path, HOSTED, csv)
    assert done.returncode != 0 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in done.stderr


def test_steps_or_inputs(tmp_path: Path) -> None:
    done = run(tmp_path, HOSTED, "u,v\n1,2\n", "--steps", "3")
    assert done.returncode != 0 and "--steps N, or --inputs" in done.stderr
    plain = HOSTED.replace("host { input v, u; output acc; run 2; }", "")
    done = run(tmp_path, plain, "u,v\n1,2\n")
    assert done.returncode != 0 and "needs a model with host inputs" in done.stderr
