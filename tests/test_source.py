"""The one reader of source files (``penps.frontend.source``): devices, FIFOs and folders
refused before reading, the size capped, for ``.penps``, ``.pep`` and ``use`` alike."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import penps
from penps.cli import main
from penps.frontend import reader as source
from penps.frontend.reader import MAX_SOURCE_BYTES, SourceFileError, read_source

ROOT = Path(__file__).resolve().parent.parent
EXCHANGE = ROOT / "models" / "examples" / "exchange.penps"


def _penps(*args: str) -> subprocess.CompletedProcess[str]:
    # a reader that reads /dev/zero or waits for a FIFO's writer never returns: a timeout
    return subprocess.run(
        [sys.executable, "-m", "penps.cli", *args], capture_output=True, text=True, timeout=60
    )


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    path = tmp_path / "pipe.penps"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
@pytest.mark.parametrize("fmt", ["penps", "pep"])
def test_check_refuses_a_device_at_once(device: str, fmt: str) -> None:
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    t0 = time.perf_counter()
    r = _penps("check", "--format", fmt, device)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == f"penps: error: {device}: not a regular file (a character device)\n"
    assert time.perf_counter() - t0 < 30


def test_run_refuses_a_fifo_without_waiting_for_a_writer(fifo: Path) -> None:
    r = _penps("run", str(fifo), "--steps", "1")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == f"penps: error: {fifo}: not a regular file (a FIFO)\n"


def test_use_of_a_device_or_fifo_is_one_diagnostic(tmp_path: Path, fifo: Path) -> None:
    model = tmp_path / "uses.penps"
    model.write_text(
        f'system U {{\n    membrane skin {{\n        use "/dev/zero" as z;\n'
        f'        use "{fifo}" as f;\n        use "{tmp_path}" as d;\n    }}\n}}\n'
    )
    r = _penps("check", str(model))
    assert r.returncode == 1
    lines = [line for line in r.stdout.splitlines() if "error[" in line]
    assert lines == [
        f"{model}:3:13: error[E0608]: cannot read `/dev/zero`: "
        "not a regular file (a character device)",
        f"{model}:4:13: error[E0608]: cannot read `{fifo}`: not a regular file (a FIFO)",
        f"{model}:5:13: error[E0608]: cannot read `{tmp_path}`: not a regular file (a folder)",
    ]


def test_the_size_is_capped_in_every_reader(tmp_path: Path, monkeypatch, capsys) -> None:
    big = tmp_path / "big.penps"
    big.write_text(EXCHANGE.read_text())
    size = big.stat().st_size
    monkeypatch.setattr(source, "MAX_SOURCE_BYTES", size - 1)
    with pytest.raises(SourceFileError, match=f"larger than .* GiB \\({size} bytes\\)"):
        read_source(big)
    with pytest.raises(OSError, match="larger than"):
        penps.load(big)
    from penps.frontend import pep, syntax

    for reader in (syntax.parse_file, pep.parse_file):
        with pytest.raises(OSError, match="larger than"):
            reader(big)
    assert main(["check", str(big)]) == 2
    assert "big.penps: larger than" in capsys.readouterr().err
    user = tmp_path / "user.penps"
    user.write_text(f'system V {{ membrane skin {{ use "{big}" as b; }} }}\n')
    assert main(["check", str(user)]) == 1
    assert "cannot read `" in capsys.readouterr().out
    monkeypatch.setattr(source, "MAX_SOURCE_BYTES", size)
    assert penps.load(big).ir is not None  # exactly at the cap: read


def test_the_cap_is_a_gibibyte_and_a_link_to_a_file_is_read(tmp_path: Path) -> None:
    assert MAX_SOURCE_BYTES == 1 << 30
    link = tmp_path / "link.penps"
    link.symlink_to(EXCHANGE)
    assert read_source(link) == EXCHANGE.read_text(encoding="utf-8-sig")
    bom = tmp_path / "bom.penps"
    bom.write_bytes(b"\xef\xbb\xbf" + EXCHANGE.read_bytes())
    assert read_source(bom) == read_source(EXCHANGE)
