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
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from sens_core.environment import configure
from sens_core.limits import Range, argument
from sens_ros.recording import BagError, read_run
from sens_ros.scene import (
    PATH_NS,
    PLAN_MARKERS_TOPIC,
    TARGET_NS,
    TUBE_MAGNIFICATION,
    TUBE_NS,
    TUBE_TBAR_NS,
    tube_markers_radius,
)

from .progress import progress

SIZE = (1024, 576)  # px, 16:9 and multiples of 16 (H.264 macroblocks)
FPS = 30
SPEED = 0.5  # video seconds per run second: half speed
HOLD_S = 1.0  # the last frame stays this long
TRACE_PERIOD_S = 0.05  # one trace segment per 50 ms of a run (smooth: the errors are)
EVERY = 10  # of the 1 kHz messages, the render reads every 10th: t̄ (a multiple of 10 ms) too
OPT_CASES = ("opt", "opt_wc", "opt_i", "opt_wc_i")  # the video's default: the first there is
TOPICS = ["/joint_states", "/sens_controller/ee_state", "/sens_controller/reference"]


class RenderError(RuntimeError):
    """Rendering cannot start (no EGL) or the input cannot be drawn."""


@dataclass
class Run:
    """One recorded run: joints over time, r_e and r_d (m, base frame) over time."""

    t_q: np.ndarray | None  # s from the first state (None: joints not loaded)
    q: np.ndarray | None  # (n, 7) rad
    t_ee: np.ndarray  # s
    r_e: np.ndarray  # (m, 3)
    r_d: np.ndarray  # (m, 3)
    tbar_s: float
    markers: list | None  # the plan markers of the bag, or None (older bags)

    @classmethod
    def load(cls, path: Path, joints: bool = True, markers: bool = True) -> Run:
        """The run of `path`: r_e, r_d every EVERY-th message; joints (all of them: the video
        lasts as long as they do) only with `joints`, else t_q and q are None; the plan
        markers only with `markers` (they do not pickle: a worker's runs go without)."""
        wanted = [*TOPICS[1:], PLAN_MARKERS_TOPIC] if markers else TOPICS[1:]
        data = read_run(path, wanted, every=EVERY)
        topics = data["topics"]
        if joints:
            topics.update(read_run(path, TOPICS[:1])["topics"])
        missing = [t for t in (TOPICS if joints else TOPICS[1:]) if t not in topics]
        if missing:
            raise BagError(f"{path} has no {', '.join(missing)}")
        states = topics.get("/joint_states")
        ee = topics["/sens_controller/ee_state"]["data"]
        ref = topics["/sens_controller/reference"]["data"]
        n = min(len(ee), len(ref))
        markers = topics.get(PLAN_MARKERS_TOPIC, {}).get("messages")
        return cls(
            t_q=None if states is None else (states["stamp_ns"] - states["stamp_ns"][0]) * 1e-9,
            q=None if states is None else np.asarray(states["position"], float),
            t_ee=ee[:n, 0] - ee[0, 0],
            r_e=ee[:n, 1:4],
            r_d=ref[:n, 1:4],
            tbar_s=float(data["metadata"].get("tbar", ee[n - 1, 0])),
            markers=list(markers[0].markers) if markers else None,
        )

    @property
    def duration_s(self) -> float:
        return float(self.t_q[-1])

    def joints_at(self, t_s: float) -> np.ndarray:
        return self.q[min(np.searchsorted(self.t_q, t_s), len(self.q) - 1)]

    def magnified(self, magnify: float) -> np.ndarray:
        """r_d + M (r_e − r_d): the trace drawn, (m, 3)."""
        return self.r_d + magnify * (self.r_e - self.r_d)

    def index_at(self, t_s: float) -> int:
        """The row of r_e, r_d nearest to t_s."""
        return int(np.argmin(np.abs(self.t_ee - t_s)))

    def final_error_m(self) -> float:
        k = self.index_at(self.tbar_s)
        return float(np.linalg.norm(self.r_e[k] - self.r_d[k]))


@dataclass
class Plan:
    """What is drawn of the plan: path, target, tube ellipsoids (centre, radius), tube at t̄."""

    path: np.ndarray
    target: np.ndarray
    tube: list[tuple[np.ndarray, np.ndarray]]
    tube_tbar: tuple[np.ndarray, np.ndarray] | None

    @classmethod
    def of(cls, run: Run) -> Plan:
        if run.markers is None:
            k = run.index_at(run.tbar_s)
            return cls(run.r_d, run.r_d[k], [], None)
        by_ns: dict[str, list] = {}
        for m in run.markers:
            by_ns.setdefault(m.ns, []).append(m)

        def center(m) -> np.ndarray:
            return np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])

        tube = [(center(m), tube_markers_radius(m)) for m in by_ns.get(TUBE_NS, [])]
        at_tbar = [(center(m), tube_markers_radius(m)) for m in by_ns.get(TUBE_TBAR_NS, [])]
        return cls(
            np.array([[p.x, p.y, p.z] for p in by_ns[PATH_NS][0].points]),
            center(by_ns[TARGET_NS][0]),
            tube,
            at_tbar[0] if at_tbar else None,
        )


def load_runs(bags: dict[str, list[Path]], cases, log, workers: int = 2) -> dict[str, list[Run]]:
    """The runs of `cases`: the first of each here (the arm's joints and the plan's markers
    are its), the others on `workers` processes (decoding the bags is most of a render)."""
    rest = [(c, p) for c in cases for p in bags[c][1:]]
    if not rest:
        return {c: [Run.load(bags[c][0])] for c in cases}
    start = time.perf_counter()
    log(f"reading {len(rest) + len(cases)} runs ...")
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(rest)), mp_context=spawn) as pool:
        loads = pool.map(partial(Run.load, joints=False, markers=False), [p for _, p in rest])
        out = {c: [Run.load(bags[c][0])] for c in cases}  # while the workers start and read
        for done, ((case, _), run) in enumerate(zip(rest, loads, strict=True), 1):
            out[case].append(run)
            progress(done, len(rest), start)
    return out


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


def video_frames(duration_s: float, fps: float, speed: float) -> np.ndarray:
    """Run times (s) of the video's frames: the run at `speed`, then HOLD_S on its end."""
    n_run = int(np.floor(duration_s / speed * fps)) + 1
    times = np.minimum(np.arange(n_run) * speed / fps, duration_s)
    return np.r_[times, np.full(round(HOLD_S * fps), duration_s)]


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
    from .picture import Picture, render_still, render_video  # the first import of mujoco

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
