"""`swarmcap replay` and `swarmcap report`: a recorded flight in the web view, and its
metrics, figures and summary."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from pathlib import Path

from gcs.cli.flight import add_token_argument, bad_token
from gcs.log.reader import RecordingError, read_recording

__all__ = ["add_replay_arguments", "add_report_arguments", "main_replay", "main_report"]


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a recording (swarmcap sim / fly --record)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080,
                   help="web view port (default 8080; the next free one if taken)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1)")
    p.add_argument("--start", type=float, default=0.0,
                   help="start this many seconds into the recording")
    p.add_argument("--duration", type=float, default=None,
                   help="stop serving after this many seconds (default: until Ctrl-C)")
    p.add_argument("--ulog", metavar="FILE|DIR", nargs="*", default=None,
                   help="the vehicles' own PX4 logs: each vehicle's own estimate drawn "
                        "(orange squares) beside what the ground station saw; with no FILE, "
                        "those the recording lists")
    add_token_argument(p)


def main_replay(args: argparse.Namespace) -> int:
    from gcs.log.replay import serve

    try:
        rec = read_recording(args.file)
        if not len(rec):
            raise RecordingError(f"{args.file}: no control ticks to replay")
    except RecordingError as e:
        print(f"swarmcap replay: {e}", file=sys.stderr)
        return 2
    if rec.truncated:
        print(f"swarmcap replay: warning: {rec.describe()}", file=sys.stderr)
    else:
        print(rec.describe())
    if not 0 < args.speed <= 64:
        print(f"swarmcap replay: --speed {args.speed}: must be in (0, 64]", file=sys.stderr)
        return 2
    if (bad := bad_token(args.token)) is not None:
        print(f"swarmcap replay: {bad}", file=sys.stderr)
        return 2

    px4 = None
    if args.ulog is not None:
        from gcs.log.px4_report import own_estimates

        sources = args.ulog or [p for paths in rec.ulogs.values() for p in paths]
        if not sources:
            print(f"swarmcap replay: {args.file}: --ulog without files, and the recording "
                  "lists no ULog", file=sys.stderr)
        else:
            px4 = own_estimates(rec, sources, lambda s: print(f"swarmcap replay: {_line(s)}",
                                                             file=sys.stderr))
            print(f"PX4's own estimates of {', '.join(px4) or 'no vehicle'} (orange)")

    async def run() -> None:
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signal.SIGINT, task.cancel)
        print("Ctrl-C to stop", flush=True)
        with contextlib.suppress(asyncio.CancelledError):
            await serve(rec, args.host, args.port, args.speed, args.start, args.duration,
                        log=lambda s: print(s, flush=True), token=args.token, px4=px4)

    asyncio.run(run())
    return 0


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", metavar="FILE.mcap", nargs="+",
                   help="flight recordings (swarmcap sim/fly --record); with several, each "
                        "gets its report and they are compared side by side")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="where to write the report (default: <FILE stem>-report/ next to "
                        "it); with several files, the comparison and, in DIR/<stem>-report/, "
                        "each report (default: comparison-report/ next to the first file, "
                        "each report next to its file)")
    p.add_argument("--ulog", metavar="FILE|DIR", nargs="*", default=None,
                   help="the vehicles' own PX4 logs (ULog files, or folders of them) beside "
                        "the recording: each matched to its vehicle by MAV_SYS_ID, aligned "
                        "by the commands' echo, reviewed (px4_*.png, px4.json, a section "
                        "of report.md); with no FILE, those the recording lists (a flight "
                        "on swarmcap px4)")


def _line(x) -> str:
    return " ".join(str(x).split())


def _one_report(src: Path, out: Path, ulog: list[str] | None = None):
    """Write the report of one recording; (rec, metrics), or None after a one-line error."""
    from gcs.log.markdown import fmt as _f
    from gcs.log.markdown import write_report
    from gcs.log.metrics import flight_metrics

    try:
        rec = read_recording(src)
    except RecordingError as e:
        print(f"swarmcap report: {_line(e)}", file=sys.stderr)
        return None
    if not len(rec) and not rec.events:
        why = f"truncated ({rec.problem}) " if rec.truncated else ""
        print(f"swarmcap report: {_line(f'{src}: {why}before its first complete control tick')}"
              ": nothing to report", file=sys.stderr)
        return None
    if rec.truncated:
        print(f"swarmcap report: warning: {_line(rec.describe())}; reporting that part",
              file=sys.stderr)
    m = flight_metrics(rec)
    try:
        paths = write_report(rec, out, m)
    except OSError as e:
        print(f"swarmcap report: cannot write {out}: {e.strerror or e}", file=sys.stderr)
        return None
    model = _model_section(rec, out)
    if model is not None:
        paths.insert(-2, model[0])
    px4_lines = []
    if ulog is not None:
        from gcs.log.px4_report import px4_section

        sources = ulog or [p for paths_ in rec.ulogs.values() for p in paths_]
        if not sources:
            why = f"{src}: --ulog without files, and the recording lists no ULog"
            print(f"swarmcap report: {why} (flown without swarmcap px4?)", file=sys.stderr)
        else:
            try:
                more, px4_lines = px4_section(rec, out, sources, lambda s: print(
                    f"swarmcap report: {_line(s)}", file=sys.stderr))
            except OSError as e:
                print(f"swarmcap report: cannot write {out}: {e.strerror or e}", file=sys.stderr)
                more = []
            paths[-2:-2] = more
    for p in paths:
        print(p)
    lo = m["loop"]
    cap = f"captured at {m['capture_time_s']:.2f} s" if m["success"] else "not captured"
    sep = (f"min separation {m['min_separation_m']:.2f} m ({'-'.join(m['closest_pair'])} at "
           f"{m['closest_time_s']:.1f} s)" if m["closest_pair"] else "min separation -")
    print(f"{cap}; path {m['path_length_total_m']:.1f} m total, "
          f"{_f(m['path_length_mean_m'], 'm', 1)} per UAV; {sep}; "
          f"collisions {m['collisions']}")
    print(f"{m['ticks']} ticks, {m['duration_s']:.1f} s; loop lateness p99 "
          f"{_f(lo['lateness_ms']['p99'])} ms, compute p99 {_f(lo['compute_ms']['p99'])} ms, "
          f"overruns {lo['overruns']}; safety-filter corrections "
          f"{m['safety_filter_corrections']}")
    if model is not None:
        print(f"vehicle model against the flight ({model[1]} windows): RMS east/north/up "
              + " / ".join(f"{x:.3f}" for x in model[2]) + " m/s")
    for line in px4_lines:
        print(f"PX4 {line}")
    return rec, m


def main_report(args: argparse.Namespace) -> int:
    from gcs.log.compare import comparison_table, write_comparison

    files = [Path(f) for f in args.files]
    several = len(files) > 1
    if several and args.ulog is not None:
        print("swarmcap report: --ulog: one recording at a time (its vehicles' logs)",
              file=sys.stderr)
        return 2
    done = []
    used: set[str] = set()
    for src in files:
        out = src.with_name(f"{src.stem}-report")
        if args.out and not several:
            out = Path(args.out)
        elif args.out:  # several: every report inside DIR, a name twice gets a number
            name, k = f"{src.stem}-report", 2
            while name in used:
                name, k = f"{src.stem}-{k}-report", k + 1
            used.add(name)
            out = Path(args.out) / name
        r = _one_report(src, out, args.ulog)
        if r is not None:
            done.append(r)
    failed = len(files) - len(done)
    if several and len(done) >= 2:
        out = Path(args.out) if args.out else files[0].with_name("comparison-report")
        try:
            paths, rows = write_comparison([r for r, _ in done], [m for _, m in done], out)
        except OSError as e:
            print(f"swarmcap report: cannot write {out}: {e.strerror or e}", file=sys.stderr)
            return 2
        for p in paths:
            print(p)
        print(comparison_table(rows))
    elif several:
        print(f"swarmcap report: {failed} of {len(files)} recordings could not be "
              "reported: nothing to compare", file=sys.stderr)
    return 2 if failed else 0


def _model_section(rec, out: Path):
    """The model-against-flight figure and section of report.md, or None when the
    recording has no stretch of offboard flight long enough to replay."""
    from gcs.analysis.model_check import check_model, markdown_section, write_model_figure

    c = check_model(rec)
    if not c.n_windows:
        return None
    png = write_model_figure(c, out / "model_vs_flight.png")
    md = out / "report.md"
    md.write_text(md.read_text() + markdown_section(c, png.name))
    return png, c.n_windows, c.rms
