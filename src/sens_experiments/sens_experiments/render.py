"""`sens-render`: a video and a still of recorded runs, the arm in MuJoCo with its tubes.

    sens-render PATH [--out FILE.mp4] [--still FILE.png] [--case NAME] [--magnify M]
                [--size W H] [--fps F] [--speed S]

PATH is one recorded run (MCAP) or a campaign folder (one sub-folder of run_*.mcap per case).
The video shows the arm of the case's first run (MuJoCo, the one URDF with example-robot-data's
meshes as visual geometry only), the nominal EE path, the target, the predicted position tube
as translucent ellipsoids and the recorded EE trace of every run of the case. Tubes, traces
and final points are drawn about the reference magnified M times (default 50): a point r_e
is drawn at r_d + M·(r_e − r_d), a tube radius r as M·r, because they are millimetres. The
still ("paper Fig. 1") puts the cases `init` and the video's OPT case side by side at t̄:
the final points of all runs around the target and the tube at t̄, magnified alike.

Everything comes from the bags: joints from /joint_states, r_e and r_d from the controller's
topics, path, target and tube from the plan markers (older bags without them: the path is
the reference, and no tube is drawn). Rendering is offscreen through EGL (`MUJOCO_GL=egl`,
set by `main` unless given); the video is H.264 MP4 through imageio-ffmpeg's own ffmpeg.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from sens_core.environment import configure
from sens_core.limits import Range, argument
from sens_ros.recording import BagError
from sens_ros.scene import TUBE_MAGNIFICATION

from .render_input import SIZE, RenderError, load_runs

FPS = 30
SPEED = 0.5  # video seconds per run second: half speed
OPT_CASES = ("opt", "opt_wc", "opt_i", "opt_wc_i")  # the video's default: the first there is


def cases_of(path: Path) -> dict[str, list[Path]]:
    """{case: its run bags} of a run file, a folder of runs, or a campaign folder."""
    if path.is_file():
        return {path.stem: [path]}
    if not path.is_dir():
        raise BagError(f"{path} is neither an MCAP file nor a folder")
    own = sorted(path.glob("*.mcap"))
    if own:
        return {path.name: own}
    cases = {d.name: sorted(d.glob("*.mcap")) for d in sorted(path.iterdir()) if d.is_dir()}
    cases = {name: bags for name, bags in cases.items() if bags}
    if not cases:
        raise BagError(f"{path} has no .mcap files, nor folders of them")
    return cases


def video_case(cases: dict[str, list[Path]], case: str | None) -> str:
    """The case of the video: `case`, else the first of OPT_CASES there is, else the first."""
    if case is not None:
        if case not in cases:
            raise BagError(f"no case {case!r} here (there are {', '.join(cases)})")
        return case
    return next((c for c in OPT_CASES if c in cases), next(iter(cases)))


REPORT_SECTION = "## Pictures (sens-render)"


def link_in_report(report: Path, files: list[Path], magnify: float) -> None:
    """Add (or replace) the section of `report` that links the pictures beside it."""
    text = report.read_text().split(f"\n{REPORT_SECTION}\n")[0].rstrip("\n")
    lines = [f"Tubes, traces and final points magnified {magnify:g}x about the reference.", ""]
    for f in files:
        rel = os.path.relpath(f, report.parent)
        lines.append(f"![{f.stem}]({rel})" if f.suffix == ".png" else f"- video: [{rel}]({rel})")
    report.write_text(f"{text}\n\n{REPORT_SECTION}\n\n" + "\n".join(lines) + "\n")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sens-render", description=__doc__.splitlines()[0])
    p.add_argument("path", type=Path, help="a recorded run (.mcap) or a campaign folder")
    p.add_argument(
        "--out", type=Path, help="the video, .mp4 (default PATH/render.mp4, or beside a run file)"
    )
    p.add_argument(
        "--still",
        type=Path,
        help="the INIT vs OPT still, .png (default: beside the video, render_fig1.png)",
    )
    p.add_argument("--no-still", dest="make_still", action="store_false")
    p.add_argument("--no-video", dest="make_video", action="store_false")
    p.add_argument("--case", help="the case of the video (default: the first OPT case)")
    p.add_argument(
        "--magnify",
        type=argument(Range(1.0, 1e4)),
        default=TUBE_MAGNIFICATION,
        help=f"magnification of tubes, traces and final points (default {TUBE_MAGNIFICATION:g})",
    )
    p.add_argument(
        "--size",
        type=argument(Range(16, 4096), integer=True),
        nargs=2,
        default=SIZE,
        metavar=("W", "H"),
        help=f"pixels (default {SIZE[0]} {SIZE[1]})",
    )
    p.add_argument(
        "--fps",
        type=argument(Range(1.0, 240.0)),
        default=FPS,
        help=f"frames per second (default {FPS})",
    )
    p.add_argument(
        "--speed",
        type=argument(Range(0.01, 100.0)),
        default=SPEED,
        help=f"run seconds per video second (default {SPEED:g})",
    )
    return p


def main(argv=None) -> int:
    configure()
    args = parser().parse_args(argv)
    if "MUJOCO_GL" not in os.environ:  # mujoco reads it at import: offscreen, headless
        os.environ["MUJOCO_GL"] = "egl"
    # The first import of mujoco, after MUJOCO_GL (render_input, above, has none).
    from .picture import Picture, render_still, render_video

    folder = args.path if args.path.is_dir() else args.path.parent
    out = args.out or folder / (f"{args.path.stem}.mp4" if args.path.is_file() else "render.mp4")
    still = args.still or out.with_name("render_fig1.png")

    def log(*a):
        print(*a, file=sys.stderr, flush=True)

    picture = None
    try:
        bags = cases_of(args.path)
        shown = video_case(bags, args.case)
        panels = [c for c in ("init", shown) if c in bags] or [shown]
        runs = load_runs(bags, dict.fromkeys([*panels, shown]), log)
        picture = Picture(tuple(args.size))
        written = []
        if args.make_still:
            still.parent.mkdir(parents=True, exist_ok=True)
            render_still(
                picture, {c: runs[c] for c in dict.fromkeys(panels)}, still, args.magnify, log
            )
            written.append(still)
        if args.make_video:
            out.parent.mkdir(parents=True, exist_ok=True)
            render_video(picture, runs[shown], out, args.magnify, args.fps, args.speed, log)
            written.append(out)
        report = folder / "report.md"
        if report.is_file() and written:
            link_in_report(report, written, args.magnify)
            log(f"linked them in {report}")
    except (BagError, RenderError, OSError, ValueError, KeyError) as err:
        print(f"sens-render: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 1
    finally:
        if picture is not None:
            picture.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
