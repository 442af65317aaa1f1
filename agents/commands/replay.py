"""`minifab replay FILE.jsonl --out FILE.gif [--plot FILE.png]`: an animation and a path plot of a recording.

The recording is replayed through the monitor's `Auditor` and sampled at ``fps`` frames per second of animation,
each frame ``speed / fps`` seconds of run apart: platen and areas (each held area tinted with its holder's colour,
red if two couriers hold it), footprints (edged red while colliding or outside their held areas), short trails,
and the time, missions done and violation counts. The GIF is written with matplotlib's Pillow writer (Agg).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from minifab.agents.errors import InputError
from minifab.agents.monitor.auditor import load_audit_layout
from minifab.agents.monitor.report import resolve_layout
from minifab.agents.viz.replay import GIF_DPI, sample, write_animation, write_path_plot

MAX_FPS = 10.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("replay", help="animate a recording (GIF) and plot its paths")
    parser.add_argument("files", nargs="+", metavar="FILE.jsonl", help="recording (several files are merged)")
    parser.add_argument("--out", required=True, metavar="FILE.gif", help="where to write the animation")
    parser.add_argument("--plot", metavar="FILE.png", help="also write a static plot of the paths")
    parser.add_argument("--layout", metavar="FILE", help="layout file (default: the one the header names)")
    parser.add_argument("--fps", type=float, default=MAX_FPS, help=f"frames per second (≤ {MAX_FPS:g}, default "
                        "%(default)g)")
    parser.add_argument("--speed", type=float, default=1.0, help="run seconds per animation second (default 1)")
    parser.add_argument("--max-frames", type=int, default=400, help="cap on frames (default %(default)d)")
    parser.add_argument("--dpi", type=float, default=GIF_DPI,
                        help="resolution of the GIF (default %(default)g: 1050 px wide)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 0 < args.fps <= MAX_FPS:
        raise InputError(f"--fps {args.fps:g}: must be in (0, {MAX_FPS:g}] (keeps GIFs small)")
    if not args.speed > 0:
        raise InputError(f"--speed {args.speed:g}: must be positive")
    if args.max_frames < 2:
        raise InputError(f"--max-frames {args.max_frames}: must be at least 2")
    if not str(args.out).lower().endswith(".gif"):
        raise InputError(f"--out {args.out}: the animation is a GIF, name it FILE.gif")
    from minifab.agents.recording import read_header

    header = read_header(args.files[0])
    layout = load_audit_layout(resolve_layout(header, Path(args.files[0]), args.layout))
    replay = sample(args.files, layout, fps=args.fps, speed=args.speed, max_frames=args.max_frames)
    from minifab.agents.progress import progress_bar

    bar = progress_bar(len(replay.frames), f"rendering {args.out}")
    try:
        gif = write_animation(replay, layout, args.out, fps=args.fps, dpi=args.dpi, progress=bar)
    finally:
        bar.close()
    print(f"wrote {gif} ({len(replay.frames)} frames, {gif.stat().st_size / 1e6:.2f} MB)")
    if args.plot:
        print(f"wrote {write_path_plot(replay, layout, args.plot)}")
    return 0
