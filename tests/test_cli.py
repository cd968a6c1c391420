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
    for name in ("sim", "fly", "sitl", "px4", "eval", "replay", "report", "bench", "fit"):
        assert f"    {name} " in out


@pytest.mark.parametrize("argv, words", [
    (["--method", "magic"], "--method 'magic': unknown"),
    (["--target", "teleport"], "target.strategy = 'teleport'"),
])
def test_sim_refuses_an_unknown_method_or_target_before_flying(capsys, argv, words):
    assert main(["sim", "--headless", "--duration", "1", "--no-record", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1


def test_bench_json_rows(capsys):
    assert main(["bench", "--n", "4", "--ticks", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("ticks", "iterative_ticks"):
        assert [r["n"] for r in out[key]] == [4]
        for r in out[key]:
            assert 0 < r["median_ms"] <= r["p99_ms"] and r["ratio"] > 0  # a figure, not a bound


def test_the_views_token_is_not_recorded_with_the_command_line():
    from gcs.cli.flight import redacted

    assert redacted(["sim", "--token", "s3cret-s3cret-s3cret", "--record", "x.mcap",
                     "--token=an0ther-an0ther-an0ther"]) == [
        "sim", "--token", "***", "--record", "x.mcap", "--token=***"]
    assert redacted(["fly", "swarm.toml"]) == ["fly", "swarm.toml"]


def test_the_views_token_can_come_from_the_environment(monkeypatch, tmp_path, capsys):
    """$SWARMCAP_VIEW_TOKEN keeps the secret out of the process list (/proc/PID/cmdline);
    a short one is refused with the variable named, before anything flies."""
    from gcs.cli import build_parser

    monkeypatch.setenv("SWARMCAP_VIEW_TOKEN", "from-the-environment-1234")
    for argv in (["sim"], ["replay", "x.mcap"]):
        assert build_parser().parse_args(argv).token == "from-the-environment-1234"
    assert build_parser().parse_args(["sim", "--token", "x" * 20]).token == "x" * 20
    monkeypatch.setenv("SWARMCAP_VIEW_TOKEN", "short")
    assert main(["sim", "--duration", "1"]) == 2
    assert "$SWARMCAP_VIEW_TOKEN" in capsys.readouterr().err


def test_the_operator_console_runs_each_command_and_says_when_one_fails(monkeypatch, capsys):
    """One letter a line on a terminal: each command runs to its end and a refused one
    is printed with its name, not lost as an unretrieved task exception. (Its task is
    also kept while it runs: the event loop holds tasks only weakly.)"""
    import asyncio
    import io
    import os

    from gcs.cli.run import _operator_console

    class Operator:
        calls: list[str] = []

        async def _after(self, what):
            await asyncio.sleep(0.05)
            self.calls.append(what)

        async def start(self):
            await self._after("start")

        async def hold_all(self):
            await self._after("hold")
            raise RuntimeError("c2 refused hold")

        async def resume(self):
            await self._after("resume")

        async def land_all(self):
            await self._after("land")

        async def return_all(self):
            await self._after("return")

        async def kill_all(self, confirm=False):
            await self._after(f"kill {confirm}")

    r, w = os.pipe()
    tty = io.TextIOWrapper(io.FileIO(r, "r"), line_buffering=True)
    tty.isatty = lambda: True
    monkeypatch.setattr("sys.stdin", tty)
    flight = Operator()

    async def go():
        with _operator_console(flight):
            for line in (b"h\n", b"k\n", b"no\n", b"k\n", b"yes\n", b"l\n"):
                os.write(w, line)
                await asyncio.sleep(0.2)
            for _ in range(100):  # a loaded machine
                if len(flight.calls) == 3:
                    break
                await asyncio.sleep(0.1)

    try:
        asyncio.run(go())
    finally:
        os.close(w)
        tty.close()
    assert flight.calls == ["hold", "kill True", "land"]
    out = capsys.readouterr().out
    assert "hold all: RuntimeError: c2 refused hold" in out and "kill cancelled" in out


def test_logs_refuses_bad_arguments_and_names_vehicles_not_found(tmp_path, capsys):
    """`swarmcap logs` (downloading PX4's logs; the PX4 tier downloads one): each refusal
    in one line, exit 2, nothing sent to any vehicle."""
    from gcs.cli.px4 import write_config

    cfg = tmp_path / "swarm.toml"
    write_config(cfg, 2, 2.0)
    for argv, words in ((["--last", "0"], "--last 0: must be >= 1"),
                        (["--vehicles", "c9"], "no vehicle c9"),
                        (["--timeout", "1"], "not found within 1 s")):
        assert main(["logs", str(cfg), "--out", str(tmp_path / "logs"), *argv]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err
    assert main(["logs", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err
