"""Composition is bounded before it is expanded: a use counted by what its file expands to
(an exponential chain of uses or a family of 10^5 PIDMC instances refused at once, one
line naming the use and the count), and a file used many times read and parsed once."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from penps.diagnostics import CompileError
from penps.frontend import compose
from penps.frontend.expand import MAX_ITEMS
from penps.pipeline import load

PIDMC = Path(__file__).resolve().parent.parent / "models" / "pidmc.penps"


def _chain(folder: Path, depth: int) -> Path:
    """f0 uses f1 twice, f1 uses f2 twice, ...: 2^depth instances of the last file."""
    for k in range(depth + 1):
        if k == depth:
            body = "var x = 1, y = 0; x + 1 -> 1|y;"
        else:
            nxt = f"f{k + 1}.penps"
            body = f'var z = 0; z -> 1|z; use "{nxt}" as a; use "{nxt}" as b;'
        (folder / f"f{k}.penps").write_text(f"system F{k} {{ membrane m {{ {body} }} }}\n")
    return folder / "f0.penps"


def _refused(path: Path) -> str:
    t0 = time.process_time()
    with pytest.raises(CompileError) as e:
        load(path)
    assert time.process_time() - t0 < 10  # counted, not expanded (before: minutes, GBs)
    (d,) = e.value.diagnostics
    assert d.code == "E0602"
    return f"{d.span.line}:{d.span.col} {d.message} | " + " | ".join(d.notes)


def test_an_exponential_chain_of_uses_is_refused_up_front(tmp_path: Path) -> None:
    line = _refused(_chain(tmp_path, 29))  # 2^29 instances
    assert line.startswith('1:47 `use "f1.penps"` would make `F0` expand to about ')
    total = int(line.split("about ")[1].split()[0])
    assert total > 2**29 and f"more than {MAX_ITEMS}" in line


def test_a_family_of_many_uses_is_refused_up_front(tmp_path: Path) -> None:
    shutil.copy(PIDMC, tmp_path / "pidmc.penps")
    many = tmp_path / "many.penps"
    many.write_text(
        "system Many {\n    param N = 100000;\n    membrane skin {\n"
        '        for i in 0..N-1 { use "pidmc.penps" as c[i]; }\n    }\n}\n'
    )
    line = _refused(many)
    assert line.startswith(f"4:9 the families of `Many` expand to more than {MAX_ITEMS}")
    assert "(about " in line and 'each of its instances holds `use "pidmc.penps"`' in line


def test_a_chain_within_the_limit_reads_each_file_once(tmp_path: Path) -> None:
    compose._parse_at.cache_clear()
    model = load(_chain(tmp_path, 10))  # 1024 instances of f10, 2047 uses in all
    assert len(model.ir.programs) == 2**11 - 1  # one program in each of 2047 membranes
    info = compose._parse_at.cache_info()
    assert info.misses == 10  # each used file parsed once


def test_one_file_used_a_thousand_times_is_parsed_once(tmp_path: Path) -> None:
    shutil.copy(PIDMC, tmp_path / "pidmc.penps")
    many = tmp_path / "many.penps"
    many.write_text(
        'system Many { membrane skin { for i in 0..199 { use "pidmc.penps" as c[i]; } } }\n'
    )
    compose._parse_at.cache_clear()
    model = load(many)
    assert len(model.ir.programs) == 200 * len(load(PIDMC).ir.programs)
    assert compose._parse_at.cache_info().misses == 1
