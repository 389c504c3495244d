"""Sensor records (``pipeline.sensors``): the fast reader and the careful one give the same columns, bad
cells are named by line and column, and a large record is read without holding its rows."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.sensors import load_sensors


def _write(path, header: str, rows: list[str]) -> None:
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8-sig")


def test_clean_and_gappy_records_read_alike(tmp_path):
    t = np.arange(20) * 0.01
    x = np.round(np.sin(7 * t), 6)
    clean = tmp_path / "clean.csv"
    _write(clean, "time[ms],LVDT1[mm],A1[g]",
           [f"{1000 * a:.3f},{b},{2 * b}" for a, b in zip(t, x, strict=True)])
    rec = load_sensors(clean, ["LVDT1", "A1"])
    assert rec.time_column == "time[ms]" and rec.fs_hz == pytest.approx(100.0)
    np.testing.assert_allclose(rec.t_s, t, atol=1e-9)
    np.testing.assert_array_equal(rec.values["LVDT1"], x)
    np.testing.assert_allclose(rec.values["A1"], 2 * x * 9.80665)
    # the same record with a blank line, quoted cells and a missing sample: the careful reader
    rows = [f'{1000 * a:.3f},"{b}",{2 * b}' for a, b in zip(t, x, strict=True)]
    rows[5] = f"{1000 * t[5]:.3f},,{2 * x[5]}"
    rows.insert(3, "")
    gappy = tmp_path / "gappy.csv"
    _write(gappy, "time[ms],LVDT1[mm],A1[g]", rows)
    rec2 = load_sensors(gappy, ["LVDT1", "A1"])
    np.testing.assert_allclose(rec2.t_s, t, atol=1e-9)
    assert np.isnan(rec2.values["LVDT1"][5])
    np.testing.assert_array_equal(np.delete(rec2.values["LVDT1"], 5), np.delete(x, 5))
    np.testing.assert_allclose(rec2.values["A1"], rec.values["A1"])


def test_bad_cells_are_named(tmp_path):
    rows = [f"{i * 0.01:.2f},{i}" for i in range(12)]
    rows.insert(2, "")  # a blank line: the file's line numbers still count it
    rows[8] = "0.07,n/a"
    bad = tmp_path / "bad.csv"
    _write(bad, "t,LVDT1[mm]", rows)
    with pytest.raises(InputError, match=r"bad.csv: line 10, column 'LVDT1\[mm\]': 'n/a' is not a number"):
        load_sensors(bad, ["LVDT1"])
    for cell, message in [
        ("0.07,inf", r"line 10, column 'LVDT1\[mm\]': non-finite value 'inf'"),
        (",7", r"line 10, column 't': an empty cell"),
        ("0.05,7", r"time column 't' is not strictly increasing at sample 8 "),
    ]:
        rows[8] = cell
        _write(bad, "t,LVDT1[mm]", rows)
        with pytest.raises(InputError, match=message):
            load_sensors(bad, ["LVDT1"])


def test_a_large_record_is_read_without_holding_its_rows(tmp_path):
    n = 400_000
    path = tmp_path / "big.csv"
    t = np.arange(n) / 1000.0
    with path.open("w") as fh:
        fh.write("time[s],LVDT1[mm],A1[g],T[C]\n")
        np.savetxt(fh, np.c_[t, np.sin(t), np.cos(t), t], delimiter=",", fmt="%.6f")
    out_bytes = 3 * n * 8  # t_s and the two sensors' columns
    for gap in (False, True):
        if gap:  # one empty cell: the row-by-row reader
            text = path.read_text().splitlines()
            text[100] = text[100].split(",", 1)[0] + ",,0.5,1"
            path.write_text("\n".join(text) + "\n")
        tracemalloc.start()
        rec = load_sensors(path, ["LVDT1", "A1"])
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert rec.t_s.size == n and np.isnan(rec.values["LVDT1"][99]) == gap
        # a list of rows would take ~10× the file (measured: 623 MB peak for a 61 MB file before)
        assert peak < 4 * out_bytes, (gap, peak / 1e6)
