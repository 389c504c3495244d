"""The ``vbi`` command line (CONTRACT §1).

Exit status: 0 on success; 2 for a bad spec, a bad video or bad arguments (one line on stderr naming
what is wrong, no traceback); 1 for anything else.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TextIO

from pipeline.errors import InputError


class ProgressBar:
    """A progress bar on stderr: redrawn in place on a terminal, a line every 10 % otherwise."""

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30):
        self.stream, self.width = stream, width
        self.tty = stream.isatty()
        self.t0 = time.perf_counter()
        self._last_decile = -1

    def __call__(self, stage: str, fraction: float) -> None:
        elapsed = time.perf_counter() - self.t0
        if self.tty:
            filled = round(fraction * self.width)
            bar = "#" * filled + "." * (self.width - filled)
            self.stream.write(f"\r[{bar}] {fraction * 100:5.1f}% {stage:<6s} {elapsed:6.1f} s")
            if fraction >= 1.0:
                self.stream.write("\n")
        elif int(fraction * 10) > self._last_decile:
            self._last_decile = int(fraction * 10)
            self.stream.write(f"{stage} {fraction * 100:3.0f}% ({elapsed:.1f} s)\n")
        self.stream.flush()


def _cmd_analyze(args: argparse.Namespace) -> int:
    from pipeline.analysis import analyze
    from pipeline.results import write_result
    from pipeline.spec import load_spec

    spec = load_spec(args.spec)
    result = analyze(args.video, spec, on_progress=ProgressBar())
    paths = write_result(result, args.out)
    summary = result.summary()
    worst = min((p["valid_fraction"] for p in summary["points"] if p["kind"] == "bridge"), default=0.0)
    print(
        f"analysed {summary['video']['frames']} frames in {result.timings_s['total']:.1f} s; "
        f"worst bridge-point valid fraction {worst:.3f}; "
        f"wrote {', '.join(p.name for p in paths)} to {args.out}",
        file=sys.stderr,
    )
    return 0


def _tfa_params(text: str):
    """``--params``: "auto" or "ALPHA,BETA,GAMMA"."""
    from pipeline.tfa import Window

    if text == "auto":
        return "auto"
    try:
        a, b, g = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--params: expected 'auto' or ALPHA,BETA,GAMMA, got {text!r}") from None
    return Window(a, b, g)


def _cmd_tfa(args: argparse.Namespace) -> int:
    from pipeline import tfa
    from pipeline.results import RESULT_VERSION, Spectrogram, write_tfa_result
    from pipeline.signals import load_record

    t0 = time.perf_counter()
    params = _tfa_params(args.params)
    rec = load_record(args.signal, args.column, time_column=args.time_column, fs_hz=args.fs)
    t_load = time.perf_counter() - t0
    nyquist = rec.fs_hz / 2
    if args.f_max >= nyquist:
        raise InputError(f"--f-max {args.f_max:g} Hz is not below the Nyquist frequency {nyquist:g} Hz "
                         f"of {Path(args.signal).name} ({rec.fs_hz:g} Hz)")
    if not 0 < args.f_min < args.f_max:
        raise InputError(f"--f-min must be positive and below --f-max, got {args.f_min:g} and {args.f_max:g}")
    out = tfa.analyse_signal(rec.x, rec.fs_hz, args.f_min, args.f_max, args.method, params)
    t_tfa = time.perf_counter() - t0 - t_load
    summary = {
        "version": RESULT_VERSION,
        "source": {
            "file": Path(args.signal).name,
            "column": rec.column,
            "time_column": rec.time_column,
            "fs_hz": rec.fs_hz,
            "samples": int(rec.x.size),
            "duration_s": rec.duration_s,
            "t0_s": rec.t0_s,
        },
        "tfa": {"signal": rec.column, "axis": None, **out.summary},
        "timings_s": {"load": round(t_load, 4), "tfa": round(t_tfa, 4),
                      "total": round(time.perf_counter() - t0, 4)},
    }
    spec = Spectrogram(rec.t0_s + out.tfr.t_s, out.tfr.f_hz, out.tfr.power, out.ridge.f_hz)
    paths = write_tfa_result(summary, spec, args.out)
    g = out.tfr.grid
    print(
        f"{args.method} of {rec.x.size} samples at {rec.fs_hz:g} Hz: {g.rows.size} rows × {g.n_cols} columns "
        f"in {t_tfa:.1f} s; median ridge {summary['tfa']['ridge_median_hz']:.3f} Hz; "
        f"wrote {', '.join(p.name for p in paths)} to {args.out}",
        file=sys.stderr,
    )
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from pipeline.calibration import calibrate, parse_board, write_camera

    board = parse_board(args.board)
    cal = calibrate(args.source, board, args.square_mm, model="fisheye" if args.fisheye else "pinhole",
                    max_views=args.max_views)
    path = write_camera(cal, args.out)
    if args.report:
        import json

        Path(args.report).write_text(json.dumps(cal.report(), indent=2) + "\n")
    c = cal.camera
    print(
        f"{cal.model} calibration from {len(cal.views)} views ({cal.detected} boards found in "
        f"{cal.candidates} of {cal.frames_read} frames): RMS reprojection error {cal.rms_px:.3f} px; "
        f"fx {c['fx']:.2f}, fy {c['fy']:.2f}, cx {c['cx']:.2f}, cy {c['cy']:.2f} px; "
        f"frame coverage {cal.coverage:.0%}; wrote {path}",
        file=sys.stderr,
    )
    print("views used: " + ", ".join(v.name for v in cal.views), file=sys.stderr)
    for w in cal.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from pipeline.compare import compare, parse_assignments, parse_pairing, write_comparison

    pairings = [parse_pairing(m) for m in args.map]
    cmp = compare(
        args.result_dir, args.sensors, pairings,
        kinds=parse_assignments(args.kind, "kind"), units=parse_assignments(args.unit, "unit"),
        time_column=args.time_column, fs_hz=args.fs, lag_s=args.lag, lag_guess_s=args.lag_guess,
        max_lag_s=args.max_lag, zero=args.zero, f_min_hz=args.f_min, f_max_hz=args.f_max,
        method=args.method,
    )
    paths = write_comparison(cmp, args.out)
    s = cmp.summary()
    print(f"lag {s['lag_s']:+.4f} s (sensor time = vision time + lag)", file=sys.stderr)
    for p in s["pairs"]:
        if p["kind"] == "displacement":
            print(f"{p['point']} vs {p['sensor']}: RMSE {p['rmse_mm']:.3f} mm, peak error "
                  f"{p['peak_error_mm']:+.3f} mm, r {p['correlation']:.4f} ({p['samples']} samples)",
                  file=sys.stderr)
        else:
            print(f"{p['point']} vs {p['sensor']}: ridge median {p['ridge_vision_median_hz']} Hz (vision) vs "
                  f"{p['ridge_sensor_median_hz']} Hz (sensor), median |difference| "
                  f"{p['ridge_median_abs_diff_hz']} Hz", file=sys.stderr)
    for w in s["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {', '.join(p.name for p in paths)} to {args.out}", file=sys.stderr)
    return 0


def _synth_config(args: argparse.Namespace):
    from pipeline import synth

    overrides = {
        k: v
        for k, v in {
            "width": args.width,
            "height": args.height,
            "fps": args.fps,
            "duration_s": args.duration,
            "seed": args.seed,
        }.items()
        if v is not None
    }
    return synth.scenario_config(args.scenario, **overrides)


def _cmd_synth(args: argparse.Namespace) -> int:
    from pipeline import synth

    paths = synth.render(_synth_config(args), args.out)
    print(f"wrote {', '.join(Path(p).name for p in paths)} to {args.out}", file=sys.stderr)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pipeline import synth
    from pipeline.accuracy import displacement_accuracy, overall
    from pipeline.analysis import analyze
    from pipeline.results import write_result
    from pipeline.spec import load_spec

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vbi-demo-"))
    clip_dir = out / "clip"
    print(f"rendering the '{args.scenario}' scenario into {clip_dir} ...", file=sys.stderr)
    synth.render(_synth_config(args), clip_dir)
    spec = load_spec(clip_dir / "spec.json")
    result = analyze(clip_dir / "clip.mp4", spec, on_progress=ProgressBar())
    write_result(result, out / "result")
    truth = synth.load_truth(clip_dir / "truth.csv")
    acc = displacement_accuracy(result, truth)
    print(f"\nscale {result.scale_mm_per_px:.3f} mm/px; displacement against the synthetic truth:")
    rows = [(a.id, a.rmse_mm, a.rmse_px, a.max_mm, a.valid_fraction, a.resets) for a in acc]
    o = overall(acc)
    rows.append(("all", o["rmse_mm"], o["rmse_px"], float("nan"), o["min_valid_fraction"], o["resets"]))
    print(f"{'point':<6} {'RMSE mm':>8} {'RMSE px':>8} {'max mm':>8} {'valid':>6} {'resets':>6}")
    for pid, rmm, rpx, mx, vf, rs in rows:
        print(f"{pid:<6} {rmm:8.3f} {rpx:8.3f} {mx:8.3f} {vf:6.3f} {rs:6d}")
    print(f"\nresults in {out / 'result'}")
    return 0


def _settings():
    from pydantic import ValidationError

    from app.settings import get_settings

    try:
        return get_settings()
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(x) for x in first.get("loc", ())) or "settings"
        raise InputError(f"VBI_{field.upper()}: {first.get('msg')}") from None


def _cmd_serve(args: argparse.Namespace) -> int:
    from app.serve import serve

    return serve(_settings(), args.host, args.port)


def _cmd_api(args: argparse.Namespace) -> int:
    s = _settings()
    if not s.broker_url:
        raise InputError(
            "VBI_BROKER_URL: required for `vbi api` (the embedded broker comes with `vbi serve`)"
        )
    from app.serve import api_argv

    workers = args.workers or s.api_workers
    os.execv(sys.executable, api_argv(args.host or s.api_host, args.port or s.api_port, workers=workers))
    return 0  # not reached


def _cmd_worker(args: argparse.Namespace) -> int:
    s = _settings()
    if not s.broker_url:
        raise InputError(
            "VBI_BROKER_URL: required for `vbi worker` (the embedded broker comes with `vbi serve`)"
        )
    from app.serve import worker_argv

    s.data_dir.mkdir(parents=True, exist_ok=True)  # the beat keeps its schedule there
    argv = worker_argv(s, concurrency=args.concurrency, beat=args.beat)
    os.execv(sys.executable, argv)
    return 0  # not reached


def _cmd_db_upgrade(args: argparse.Namespace) -> int:
    from app.db import current_revision, upgrade

    s = _settings()
    s.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(s.database_url)
    print(f"database at revision {current_revision(s.database_url)}", file=sys.stderr)
    return 0


def _cmd_keys_create(args: argparse.Namespace) -> int:
    from app import keys
    from app.db import make_engine, make_sessionmaker, session_scope, upgrade

    s = _settings()
    s.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(s.database_url)
    engine = make_engine(s.database_url)
    try:
        with session_scope(make_sessionmaker(engine)) as session:
            org, key = keys.create_key(session, args.org, name=args.name or "")
            org_name = org.name
    finally:
        engine.dispose()
    print(key)
    print(f"created an API key for organisation '{org_name}' (shown once)", file=sys.stderr)
    return 0


def _add_synth_args(p: argparse.ArgumentParser, default_scenario: str | None) -> None:
    p.add_argument(
        "--scenario",
        required=default_scenario is None,
        default=default_scenario,
        help="static, handheld, handheld_hard, lens or vfr",
    )
    p.add_argument("--width", type=int, help="frame width in px")
    p.add_argument("--height", type=int, help="frame height in px")
    p.add_argument("--fps", type=float, help="nominal frame rate in Hz")
    p.add_argument("--duration", type=float, help="clip length in s")
    p.add_argument("--seed", type=int, help="random seed (the same seed renders the same clip)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vbi", description="Bridge displacement and vehicle from a phone video."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("analyze", help="run the pipeline on one clip and write the result files")
    p.add_argument("video", help="the clip (MP4, MOV, ...)")
    p.add_argument("--spec", required=True, help="job spec JSON (CONTRACT §2)")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser("tfa", help="time-frequency analysis (ST, MST, RMST) of a sensor record in a CSV file")
    p.add_argument("signal", help="CSV file with a header row (one row per sample)")
    p.add_argument("--column", required=True, help="the column to analyse")
    rate = p.add_mutually_exclusive_group(required=True)
    rate.add_argument("--time-column", help="the time column, s (evenly spaced)")
    rate.add_argument("--fs", type=float, help="the sample rate, Hz (first sample at 0 s)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--method", choices=["rmst", "mst", "st"], default="rmst", help="default rmst")
    p.add_argument("--f-min", type=float, default=0.5, help="lower edge of the band, Hz (default 0.5)")
    p.add_argument("--f-max", type=float, default=30.0, help="upper edge of the band, Hz (default 30)")
    p.add_argument("--params", default="auto", help="'auto' (default) or ALPHA,BETA,GAMMA of the MST window")
    p.set_defaults(func=_cmd_tfa)

    p = sub.add_parser("calibrate", help="camera intrinsics from a checkerboard clip or a folder of images")
    p.add_argument("source", help="a clip of the board, or a folder of images")
    p.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6 (10×7 squares)")
    p.add_argument("--square-mm", type=float, required=True, help="side of one square, mm")
    p.add_argument("--out", required=True, help="camera.json to write (the job spec's camera object)")
    p.add_argument("--fisheye", action="store_true", help="OpenCV's fisheye model (default: pinhole)")
    p.add_argument("--max-views", type=int, default=200, help="views used at most (default 200)")
    p.add_argument("--report", help="also write a JSON report (RMS, views used, warnings) to this file")
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("compare", help="compare a result with contact sensors (LVDT, accelerometer)")
    p.add_argument("result_dir", help="a result folder of `vbi analyze` (result.json, displacement.csv)")
    p.add_argument("sensors", help="sensor CSV: a time column (or --fs) and one column per sensor")
    p.add_argument("--map", action="append", required=True, metavar="POINT=SENSOR",
                   help="bridge point = sensor column (POINT:x=SENSOR for the horizontal); repeatable")
    p.add_argument("--kind", action="append", default=[], metavar="SENSOR=KIND",
                   help="displacement (default) or acceleration; repeatable")
    p.add_argument("--unit", action="append", default=[], metavar="SENSOR=UNIT",
                   help="a column's unit (mm, um, m, g, m/s^2, ...; default from the header's name[unit])")
    rate = p.add_mutually_exclusive_group()
    rate.add_argument("--time-column", help="the time column, s (default: a column named t, time, t_s, ...)")
    rate.add_argument("--fs", type=float, help="the sample rate, Hz, when there is no time column")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--lag", type=float, help="the lag, s (sensor time = vision time + lag): no search")
    p.add_argument("--lag-guess", type=float, default=0.0, help="centre of the lag search, s (default 0)")
    p.add_argument("--max-lag", type=float, default=5.0, help="half-width of the lag search, s (default 5)")
    p.add_argument("--zero", choices=["first", "mean", "none"], default="first",
                   help="how the displacement sensor is zeroed (default: at the first shared sample)")
    p.add_argument("--method", choices=["rmst", "mst", "st"], default="rmst",
                   help="accelerometers: transform")
    p.add_argument("--f-min", type=float, default=0.5, help="accelerometers: band's lower edge, Hz")
    p.add_argument("--f-max", type=float, help="accelerometers: band's upper edge, Hz (default 0.4 × fps)")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("synth", help="render a synthetic inspection clip with ground truth")
    _add_synth_args(p, None)
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("demo", help="render a synthetic clip, analyse it and print its accuracy")
    _add_synth_args(p, "handheld")
    p.add_argument("--out", help="output directory (default: a new temporary directory)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("serve", help="the embedded stack: Valkey, a worker and the API on SQLite")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.set_defaults(func=_cmd_serve)

    p = sub.add_parser("api", help="the API process (production: VBI_BROKER_URL, VBI_DATABASE_URL)")
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--workers", type=int, help="API processes (default VBI_API_WORKERS, 1)")
    p.set_defaults(func=_cmd_api)

    p = sub.add_parser("worker", help="a Celery worker process (production)")
    p.add_argument("--concurrency", type=int, default=1)
    p.add_argument("--beat", action="store_true", help="also run the periodic sweep (one worker only)")
    p.set_defaults(func=_cmd_worker)

    p = sub.add_parser("db", help="database maintenance")
    dsub = p.add_subparsers(dest="db_command", required=True)
    q = dsub.add_parser("upgrade", help="Alembic migrations to head")
    q.set_defaults(func=_cmd_db_upgrade)

    p = sub.add_parser("keys", help="API keys")
    ksub = p.add_subparsers(dest="keys_command", required=True)
    q = ksub.add_parser("create", help="print a new API key for an organisation (created if needed)")
    q.add_argument("--org", required=True)
    q.add_argument("--name", help="a label for the key")
    q.set_defaults(func=_cmd_keys_create)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "demo":
        args.width = args.width or 1280
        args.height = args.height or 720
        args.fps = args.fps or 30.0
        args.duration = args.duration or 5.0
    try:
        return args.func(args)
    except InputError as err:
        print(f"vbi {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vbi {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
