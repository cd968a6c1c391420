"""The command line: every subcommand listed, bench's JSON."""

from __future__ import annotations

import json

import pytest

from gcs.cli import main


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in ("sim", "fly", "sitl", "px4", "eval", "bench"):
        assert f"    {name} " in out


def test_bench_json_rows(capsys):
    assert main(["bench", "--n", "4", "8", "--ticks", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("ticks", "iterative_ticks"):
        assert [r["n"] for r in out[key]] == [4, 8]
        for r in out[key]:
            assert 0 < r["median_ms"] <= r["p99_ms"] and r["ratio"] > 1
