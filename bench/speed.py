"""Analysis speed against the decoder, and peak memory against clip length (issue 2).

The same clip is decoded alone (PyAV, gray frames: ``pipeline.video.iter_frames``) and analysed
(``vbi analyze``, no vehicle, no time-frequency), each in its own process, alternately, ``--repeat``
times; the medians are compared. Two figures per clip: the in-process ratio (analysis time / decode
time, both measured inside the process after imports) and the wall-clock ratio of the two commands.
Peak memory is the child process's maximum resident set size.

    python bench/speed.py [--repeat 3] [--sizes 1920x1080 3840x2160] [--durations 6 12]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pipeline import synth

# the vbi of this interpreter's environment, whether or not it is activated
VBI = str(Path(sys.executable).with_name("vbi")) if Path(sys.executable).with_name("vbi").exists() else "vbi"

DECODE = """
import json, sys, time
from pipeline.video import iter_frames
t0 = time.perf_counter(); n = 0
for f in iter_frames(sys.argv[1]):
    n += f.gray.shape[0] > 0
print(json.dumps({"frames": n, "seconds": time.perf_counter() - t0}))
"""


def _measured(cmd: list[str]) -> tuple[float, float, str]:
    """Run ``cmd`` under a fresh intermediate process: wall time (s), the command's own peak RSS (MiB),
    its stdout."""
    wrapper = (
        "import json, resource, subprocess, sys, time\n"
        "t0 = time.perf_counter()\n"
        "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "w = time.perf_counter() - t0\n"
        "if p.returncode: sys.stderr.write(p.stderr); sys.exit(p.returncode)\n"
        "r = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024\n"
        "print(json.dumps({'wall': w, 'rss': r, 'out': p.stdout}))\n"
    )
    out = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True, text=True, check=True)
    d = json.loads(out.stdout)
    return d["wall"], d["rss"], d["out"]


def bench_clip(clip: Path, spec: Path, repeat: int) -> dict[str, float]:
    dec_in, dec_wall, an_in, an_wall, dec_rss, an_rss = [], [], [], [], [], []
    for _ in range(repeat):
        w, rss, out = _measured([sys.executable, "-c", DECODE, str(clip)])
        dec_in.append(json.loads(out)["seconds"])
        dec_wall.append(w)
        dec_rss.append(rss)
        with tempfile.TemporaryDirectory() as tmp:
            w, rss, _ = _measured([VBI, "analyze", str(clip), "--spec", str(spec), "--out", tmp])
            res = json.loads((Path(tmp) / "result.json").read_text())
        an_in.append(res["timings_s"]["total"])
        an_wall.append(w)
        an_rss.append(rss)
    med = statistics.median
    return {
        "decode_s": med(dec_in),
        "analyze_s": med(an_in),
        "decode_wall_s": med(dec_wall),
        "analyze_wall_s": med(an_wall),
        "decode_rss_mib": max(dec_rss),
        "analyze_rss_mib": max(an_rss),
        "frames": res["video"]["frames"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", nargs="*", default=["1920x1080", "3840x2160"])
    ap.add_argument("--durations", nargs="*", type=float, default=[6.0, 12.0])
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--scenario", default="handheld")
    ap.add_argument("--out", default="bench/out/speed")
    a = ap.parse_args()
    print(
        f"# bench/speed.py — scenario {a.scenario}, {a.fps:g} fps, median of {a.repeat}, "
        f"{time.strftime('%Y-%m-%d')}"
    )
    print(
        "| size | s | frames | decode s | analyse s | ratio | wall decode s | wall analyse s | wall ratio "
        "| peak MiB decode | peak MiB analyse |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for size in a.sizes:
        w, h = (int(v) for v in size.split("x"))
        for dur in a.durations:
            d = Path(a.out) / f"{size}_{dur:g}s"
            if not (d / "clip.mp4").exists():
                synth.render(
                    synth.scenario_config(a.scenario, width=w, height=h, fps=a.fps, duration_s=dur), d
                )
            r = bench_clip(d / "clip.mp4", d / "spec.json", a.repeat)
            print(
                f"| {size} | {dur:g} | {r['frames']} | {r['decode_s']:.2f} | {r['analyze_s']:.2f} | "
                f"{r['analyze_s'] / r['decode_s']:.2f} | {r['decode_wall_s']:.2f} | "
                f"{r['analyze_wall_s']:.2f} | "
                f"{r['analyze_wall_s'] / r['decode_wall_s']:.2f} | {r['decode_rss_mib']:.0f} | "
                f"{r['analyze_rss_mib']:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
