"""`sens-bringup`: the whole stack as separate processes, where `ros2 launch` is not installed.

    sens-bringup [--robot panda|fr3] [--plant sim|real|fake] [--robot-ip IP]
                 [--mode lockstep|realtime] [--params FILE] [--enable-torque-control]
                 [--split] [--priority N] [--stale-timeout S] [--no-compile]
                 [--ready-timeout S]

`--robot` is the arm (robot.py's entries; every node gets `robot:=`), `--plant` what moves it:
the MuJoCo sim (default without `--robot-ip`), the real arm (the arm's backend: panda_py for
a Panda, fr3 for an FR3; default with `--robot-ip`) or the simulated backend (`fake`). The
plant is owned by `sens_controller/controller_node` itself (its `hardware` parameter: the
1 kHz loop in one process, no middleware in it; the lockstep sim's `panda_sim` node lives in
that process too); with `--split`, by a node of its own (`sens_bridge/franka_bridge_node`,
`panda_sim/sim_node`), the controller talking to it over topics (the older design, kept to
compare). A real-time sim always runs as its own node. The controller driving a robot runs
under SCHED_FIFO `--priority` (default 50, as ros2_control's) where permitted, a warning
where not; beside a robot the planner runs at nice 10, compiles always do
(sens_core.environment.batch). `--stale-timeout` sets the controller's `stale_timeout` over
the file (a real-time sim, or a PC shared with other work, wants more than its 5 ms). The
options that set a node's parameter take their type, range, default and help from its schema
(`sens_bringup.parameters`). The older
spelling `--robot sim|real|fake` still means `--plant` for the Panda. Then
`sens_planner/planner_node`. Each
runs as `<prefix>/lib/<package>/<executable> --ros-args --params-file FILE` (where
`ros2 run` finds them; prefixes from AMENT_PREFIX_PATH, then this Python's), with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST forced.

Before any node starts, the arm's compiled code is built (`sens-compile --robot ARM`, with
the friction model's when the parameter file's planner plans with it, in a child process;
seconds when cached, a few minutes on a new machine) unless `--no-compile`: no node then
compiles beside the 1 kHz loop. Then it waits, bounded, until the planner
service, the controller's action server and `/joint_states` are discoverable, prints
"ready in S s" with the processes and the ROS node list, and then waits. Ctrl-C / SIGTERM,
or any child ending, stops all of them (SIGINT, then SIGKILL after `--stop-timeout`).

Exit codes: 0 when stopped by a signal and every child stopped cleanly; 1 when a child ended
on its own or failed to stop cleanly, or the stack was not ready in time; 2 on bad usage.
`sensplan.launch.py` is the equivalent launch file for full ROS 2 installs.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

from sens_core.environment import BATCH_NICE, child_env, configure
from sens_core.processes import end_with_parent

# role: (package, executable, node name = section of the parameter file)
NODES = {
    "sim": ("panda_sim", "sim_node", "panda_sim"),
    "bridge": ("sens_bridge", "franka_bridge_node", "franka_bridge"),
    "controller": ("sens_controller", "controller_node", "sens_controller"),
    "planner": ("sens_planner", "planner_node", "sens_planner"),
}
ROBOT_NODE = {"sim": "sim", "real": "bridge", "fake": "bridge"}  # plant: role
ROBOT_PRIORITY = 50  # SCHED_FIFO of the controller that drives a robot (--priority)
JOINT_STATES = "/joint_states"
PARAMS_IN_SHARE = Path("share") / "sens_bringup" / "config" / "sensplan.yaml"
PARAMS_IN_SOURCE = Path(__file__).resolve().parents[1] / "config" / "sensplan.yaml"


# ---- ROS-free process supervision ------------------------------------------------------------
@dataclass
class Child:
    name: str
    argv: list[str]
    nice: int = 0  # added to the child's niceness before exec
    log: Path | None = None  # its output (stdout and stderr) appended here, not the supervisor's
    process: subprocess.Popen | None = field(default=None, repr=False)

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid


def _child_setup(parent_pid: int, nice: int) -> None:
    """In the child before exec: own process group (a terminal's Ctrl-C reaches the
    supervisor only, which forwards it once), SIGTERM if the supervisor dies, its nice."""
    os.setpgid(0, 0)
    end_with_parent(parent_pid)
    if nice:
        os.nice(nice)


STACKS_S = 1.0  # for a hung child to print its stacks before SIGKILL


class Supervisor:
    """Start child processes, report the first that ends, stop them all (SIGINT, then SIGKILL)."""

    def __init__(self, children: list[Child], env: dict | None = None, stop_timeout: float = 10.0):
        self.children = children
        self.env = env
        self.stop_timeout = stop_timeout

    def start(self) -> None:
        parent = os.getpid()
        try:
            for child in self.children:
                output = open(child.log, "a") if child.log is not None else None
                try:
                    child.process = subprocess.Popen(
                        child.argv,
                        env=self.env,
                        stdout=output,
                        stderr=None if output is None else subprocess.STDOUT,
                        preexec_fn=lambda nice=child.nice: _child_setup(parent, nice),
                    )
                finally:
                    if output is not None:
                        output.close()  # the child has its own descriptor
        except BaseException:
            self.stop()
            raise

    def exited(self) -> Child | None:
        """The first child that has ended, or None while all run."""
        for child in self.children:
            if child.process is not None and child.process.poll() is not None:
                return child
        return None

    def stop(self) -> dict[str, int]:
        """SIGINT to every running child, SIGKILL to those still running after stop_timeout
        (SIGUSR1 first: a node prints every thread's stack, where it hung, to its log);
        returns each child's exit code (negative: the signal that ended it)."""
        started = [c for c in self.children if c.process is not None]
        running = [c for c in started if c.process.poll() is None]
        for child in running:
            child.process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.stop_timeout
        self.killed = []
        for child in running:
            try:
                child.process.wait(timeout=max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                child.process.send_signal(signal.SIGUSR1)  # spin_node's faulthandler
                try:
                    child.process.wait(timeout=STACKS_S)
                except subprocess.TimeoutExpired:
                    child.process.kill()
                    child.process.wait()
                self.killed.append(child.name)
        return {c.name: c.process.returncode for c in started}


# ---- the stack -------------------------------------------------------------------------------
def prefixes(environ=os.environ) -> list[Path]:
    """Install prefixes to search: AMENT_PREFIX_PATH in order, then this Python's."""
    entries = [p for p in environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    found: list[Path] = []
    for entry in [*entries, sys.prefix]:
        path = Path(entry)
        if path not in found:
            found.append(path)
    return found


def find_executable(package: str, executable: str, search: list[Path]) -> Path:
    """`<prefix>/lib/<package>/<executable>`, as `ros2 run` resolves it."""
    for prefix in search:
        path = prefix / "lib" / package / executable
        if path.is_file() and os.access(path, os.X_OK):
            return path
    where = ", ".join(str(p / "lib" / package) for p in search)
    raise FileNotFoundError(f"executable {package}/{executable} not found in {where}")


def default_params(search: list[Path]) -> Path:
    """The shipped sensplan.yaml: installed share/ first, else the source tree."""
    for prefix in search:
        if (prefix / PARAMS_IN_SHARE).is_file():
            return prefix / PARAMS_IN_SHARE
    return PARAMS_IN_SOURCE


def bridge_backend(plant: str, robot: str) -> str:
    """The bridge's backend: the arm's own for the real one, else the simulated one."""
    from sens_core.robot import Robot  # here: the supervision stays light

    return Robot(robot).bridge_backend if plant == "real" else "fake"


@dataclass(frozen=True)
class StackConfig:
    """What a stack's nodes are started with over the parameter file (`node_parameters`):
    sens-bringup's options (`of`), the launch file's arguments, a campaign's own stack."""

    robot: str  # the arm
    plant: str = "sim"  # sim | real | fake
    mode: str = "lockstep"  # the sim's lockstep | realtime (a robot runs in real time)
    robot_ip: str = ""
    enable_torque_control: bool = False
    split: bool = False  # the plant in a node of its own, the controller over topics
    priority: int = 0  # SCHED_FIFO of the controller driving a robot (0: normal scheduling)
    stale_timeout: float | None = None  # the controller's (None: the parameter file's)
    params: Path | None = None  # the parameter file (`stack` needs one)
    payload_file: Path | None = None  # the planner's; read already: `payload`
    payload: object | None = None  # its UncertainPayload: the law's p_c, the robot's setLoad
    plant_friction: bool = False  # the sim's joints with the arm's friction
    sensor_noise: bool = False  # the sim's state through the arm's sensors
    # the controller's law compensates the joints' friction, and the planner plans for it
    friction_compensation: bool = False

    @classmethod
    def of(cls, args) -> StackConfig:
        """The config of sens-bringup's parsed arguments (`parse_args`)."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})


def node_parameters(role: str, config: StackConfig) -> dict:
    """The parameters of one node that the command line (or the launch arguments) sets over
    the parameter file: the arm always; the sim's mode; the robot's backend (the bridge's, or
    the controller's `hardware` when it hosts the robot), and its address and torque enable
    when given; the payload file's nominal and ellipsoid when given; the sim's joint
    friction and sensor noise when asked for; the controller's stale_timeout when given."""
    values: dict = {"robot": config.robot}
    if role == "sim":
        values["mode"] = config.mode
    hosted = role == "controller" and hosts_plant(config.plant, config.split, config.mode)
    if role == "sim" or (hosted and config.plant == "sim"):  # the sim's node, wherever it runs
        for name in ("plant_friction", "sensor_noise"):
            if getattr(config, name):
                values[name] = True
    if hosted and config.plant == "sim":  # its panda_sim node in the controller's process
        values.update(hardware="sim", mode="lockstep")
    elif hosted or role == "bridge":
        backend = bridge_backend(config.plant, config.robot)
        values["backend" if role == "bridge" else "hardware"] = backend
        if config.robot_ip:
            values["robot_ip"] = config.robot_ip
        if config.enable_torque_control:
            values["enable_torque_control"] = True
    if role == "controller" and config.plant != "sim" and config.priority:
        values["thread_priority"] = config.priority
    if role == "controller" and config.stale_timeout is not None:
        values["stale_timeout"] = config.stale_timeout
    if config.friction_compensation and role in ("controller", "planner"):
        from sens_core.payload_file import compensation_source

        # the payload file's friction when it has one (the planner's model), else the arm's
        source = compensation_source(config.payload_file) if role == "controller" else True
        values["friction_compensation"] = source
    payload = config.payload  # --payload-file's, read and checked already
    if payload is not None:  # one file: the planner's ellipsoid, the law's p_c, the setLoad
        if role == "planner":
            values["payload_file"] = str(config.payload_file)
        elif role in ("controller", "bridge"):
            values["payload_nominal" if role == "controller" else "payload"] = (
                payload.nominal.tolist()
            )
    return values


def node_nice(role: str, plant: str) -> int:
    """The niceness a node starts with: beside a robot's 1 kHz loop the planner is batch
    work (environment.batch); everything else, and the planner beside the sim, 0."""
    return BATCH_NICE if role == "planner" and plant != "sim" else 0


def node_overrides(role: str, config: StackConfig) -> list[str]:
    """node_parameters as `-p name:=value` arguments (values as ROS's parser reads them back:
    an array of doubles stays one)."""
    from sens_core.parameters import value_text

    return [
        arg
        for name, value in node_parameters(role, config).items()
        for arg in ("-p", f"{name}:={value_text(value)}")
    ]


def hosts_plant(plant: str, split: bool = False, mode: str = "lockstep") -> bool:
    """Whether the controller owns the plant in its process (its `hardware`): a robot, or
    the lockstep sim; not with `split`, nor a real-time sim (its own wall-clock node)."""
    return not split and (plant != "sim" or mode == "lockstep")


def stack_roles(plant: str, split: bool = False, mode: str = "lockstep") -> tuple[str, ...]:
    """The roles of the stack for `plant`, the node that owns the robot first: the
    controller itself (`hosts_plant`), or the sim node, or with `split` for a robot the
    bridge node that relays its states and commands over topics (the older design)."""
    if hosts_plant(plant, split, mode):
        return "controller", "planner"
    return ROBOT_NODE[plant], "controller", "planner"


def stack(config: StackConfig, search: list[Path], roles=None) -> list[Child]:
    """The children to start, robot node first (or those of `roles`, in that order)."""
    children = []
    plant = config.plant
    for role in stack_roles(plant, config.split, config.mode) if roles is None else roles:
        package, executable, name = NODES[role]
        exe = find_executable(package, executable, search)
        argv = [str(exe), "--ros-args", "--params-file", str(config.params)]
        children.append(Child(name, argv + node_overrides(role, config), node_nice(role, plant)))
    return children


def wait_ready(
    timeout_s: float, should_stop, nodes=(), reset_sim: bool = False
) -> tuple[list[str], list[str]]:
    """(what is still missing, ROS node names) once the planner service, the action server,
    /joint_states and the `nodes` are all discoverable, or on timeout or stop."""
    # ROS here: the environment is set, and the supervision above stays ROS-free
    from std_srvs.srv import Trigger

    from sens_msgs.srv import PlanTrajectory
    from sens_ros.stack_client import EXECUTE_ACTION, PLAN_SERVICE, StackClient

    client = StackClient("sens_bringup")
    node, executor = client.node, client.executor
    try:
        plan = node.create_client(PlanTrajectory, PLAN_SERVICE)
        checks = {
            PLAN_SERVICE: plan.service_is_ready,
            EXECUTE_ACTION: client.action.server_is_ready,
            JOINT_STATES: lambda: node.count_publishers(JOINT_STATES) > 0,
        }
        deadline = time.monotonic() + timeout_s
        while True:
            names = sorted(
                f"{ns.rstrip('/')}/{name}"
                for name, ns in node.get_node_names_and_namespaces()
                if name != "sens_bringup"
            )
            missing = [name for name, ready in checks.items() if not ready()]
            missing += [f"node /{n}" for n in nodes if f"/{n}" not in names]
            if not missing or should_stop() or time.monotonic() > deadline:
                break
            executor.spin_once(timeout_sec=0.05)
        if not missing and reset_sim:  # realtime sim: the arm fell before the controller ran
            reset = node.create_client(Trigger, "/panda_sim/reset")
            if reset.wait_for_service(timeout_sec=5.0):
                future = reset.call_async(Trigger.Request())
                executor.spin_until_future_complete(future, timeout_sec=5.0)
        return missing, names
    finally:
        client.close()


def planner_uncertain(params: Path) -> str:
    """The uncertain set the planner node plans with by default (its `uncertain` in the
    parameter file; the parameter's default when it names none)."""
    import yaml

    from .parameters import schemas

    planner = schemas()["planner"]
    default = planner["uncertain"].default
    try:
        sections = yaml.safe_load(params.read_text()) or {}
        value = sections.get(planner.node, {}).get("ros__parameters", {}).get("uncertain")
    except (OSError, yaml.YAMLError, AttributeError):
        return default  # the node itself reports a bad file
    return value if isinstance(value, str) and value else default


def params_problems(params: Path) -> list[str]:
    """What the stack's nodes would not take from the parameter file (`file_problems`)."""
    import yaml

    from .parameters import file_problems, schemas

    try:
        sections = yaml.safe_load(params.read_text())
    except (OSError, yaml.YAMLError) as err:
        return [f"not read: {err}"]
    return file_problems(sections if isinstance(sections, dict) else {}, schemas())


def compile_argv(robot: str, uncertain: str, compensate: bool = False) -> list[str]:
    """sens-compile of the arm's code for the paper's set and the planner's `uncertain`, and
    with `compensate` for a law compensating the friction."""
    from sens_core.friction import PAYLOAD, UNCERTAIN_SETS

    sets = [PAYLOAD] + ([uncertain] if uncertain != PAYLOAD and uncertain in UNCERTAIN_SETS else [])
    argv = [sys.executable, "-m", "sens_core.precompile", "--robot", robot]
    argv += ["--friction-compensation"] if compensate else []
    return argv + [arg for u in sets for arg in ("--uncertain", u)]


def compile_arm(
    robot: str, uncertain: str, stop: threading.Event, stop_timeout: float, compensate=False
) -> int | None:
    """`sens-compile --robot ROBOT` (and the planner's uncertain set, the friction
    compensation's pieces with `compensate`) in a child process,
    before any node starts: a first goal or plan then compiles nothing beside the 1 kHz loop
    (the FR3's sensitivity code is 37 s of gcc at 1.2 GB). Seconds when cached. None when
    done, else the exit code."""
    argv = compile_argv(robot, uncertain, compensate)
    child = Child("sens-compile", argv)
    supervisor = Supervisor([child], child_env(), stop_timeout)
    _say(f"building the {robot}'s compiled code (once per machine; seconds when cached) ...")
    supervisor.start()
    while child.process.poll() is None and not stop.is_set():
        stop.wait(0.1)
    codes = supervisor.stop()  # a stop: SIGINT, its compiler ends with it (compile_guard)
    if stop.is_set():
        _say("stopped while compiling")
        return 0 if codes["sens-compile"] in (0, -signal.SIGINT) else 1
    if codes["sens-compile"] != 0:
        _say(f"sens-compile failed with exit code {codes['sens-compile']}")
        return 1
    return None


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="sens-bringup", description=__doc__.split("\n")[0])
    from sens_core.limits import WAIT_S, argument
    from sens_core.parameters import THREAD_PRIORITY, add_flag, value_text

    from .parameters import schemas

    stack = schemas()  # the flags that set a node's parameter take its entry's type and range
    sim, controller = stack["sim"], stack["controller"]
    add_flag(
        parser,
        controller["robot"],
        "--robot",
        choices=[*controller["robot"].choices, *ROBOT_NODE],
        help="the arm; sim | real | fake: the older spelling of --plant",
    )
    parser.add_argument(
        "--plant", choices=sorted(ROBOT_NODE), help="sim | real | fake (default: real with "
        "--robot-ip, else sim)"
    )  # fmt: skip
    ip = controller["robot_ip"]
    add_flag(parser, ip, "--robot-ip", help=f"{ip.description}, for --plant real")
    mode = sim["mode"]
    modes = f"{mode.default}; a robot runs in real time"
    add_flag(parser, mode, "--mode", default=None, help="the sim's mode", default_text=modes)
    parser.add_argument("--params", type=Path, help="ROS 2 parameter file (shipped sensplan.yaml)")
    add_flag(parser, controller["enable_torque_control"], "--enable-torque-control")
    parser.add_argument(
        "--split",
        action="store_true",
        help="the plant in a node of its own (a robot behind franka_bridge_node, the lockstep "
        "sim as sim_node), the controller over topics (the older design; default: the "
        "controller owns the plant)",
    )
    add_flag(
        parser,
        THREAD_PRIORITY,
        "--priority",
        default=ROBOT_PRIORITY,  # as ros2_control's: not the node's own default
        help="SCHED_FIFO priority of the controller driving a robot, where permitted (0: "
        "normal scheduling)",
    )
    friction = sim["plant_friction"]
    add_flag(parser, friction, "--plant-friction", help=f"{friction.description} (--plant sim)")
    stale = controller["stale_timeout"]
    gap = f"the controller's {stale.name}: {stale.description}"
    own = f"the parameter file's, the node's own {value_text(stale.default)}"
    add_flag(parser, stale, "--stale-timeout", default=None, help=gap, default_text=own)
    noise = sim["sensor_noise"]
    add_flag(parser, noise, "--sensor-noise", help=f"{noise.description} (--plant sim)")
    parser.add_argument(
        "--friction-compensation",
        action="store_true",
        help="the controller's law compensates the joints' friction (the --payload-file's "
        "friction: when it has one, else the arm's description entry) and the planner plans "
        "for that law",
    )
    parser.add_argument(
        "--no-compile", action="store_true", help="skip building the arm's code before the start"
    )
    parser.add_argument(
        "--payload-file",
        type=Path,
        metavar="FILE",
        help="the payload (YAML, sens-identify --out): the planner's nominal and ellipsoid, the "
        "controller's p_c and the load announced to the robot (default: the paper's box)",
    )
    wait = argument(WAIT_S)
    parser.add_argument("--ready-timeout", type=wait, default=60.0, help="s (default 60)")
    parser.add_argument("--stop-timeout", type=wait, default=10.0, help="s before SIGKILL")
    args = parser.parse_args(argv)
    if args.robot in ROBOT_NODE:  # the older spelling: --robot PLANT, the Panda
        if args.plant is not None:
            parser.error(f"--robot {args.robot} is a plant: give --robot ARM --plant PLANT")
        args.plant, args.robot = args.robot, controller["robot"].default
    args.plant = args.plant or ("real" if args.robot_ip else "sim")
    if args.plant == "sim":
        args.mode = args.mode or mode.default
        if args.robot_ip or args.enable_torque_control:
            parser.error("--robot-ip and --enable-torque-control are for --plant real / fake")
    elif args.plant_friction:
        parser.error("--plant-friction is the sim's: a robot has the friction it has")
    elif args.sensor_noise:
        parser.error("--sensor-noise is the sim's: a robot has the sensors it has")
    else:
        if args.mode == "lockstep":
            parser.error(f"--plant {args.plant} runs in real time: --mode lockstep needs the sim")
        args.mode = "realtime"
        if args.plant == "real" and not args.robot_ip:
            parser.error("--plant real needs --robot-ip")
    args.params = (args.params or default_params(prefixes())).resolve()
    args.payload = None
    if args.payload_file is not None:  # checked before any node starts
        from sens_core.payload import InvalidPayload
        from sens_core.payload_file import read_payload_file

        args.payload_file = args.payload_file.resolve()
        try:
            args.payload = read_payload_file(args.payload_file, args.robot)
        except InvalidPayload as err:
            parser.error(str(err))
    if not args.params.is_file():
        parser.error(f"parameter file {args.params} not found")
    return args


def _say(text: str) -> None:
    print(f"sens-bringup: {text}", flush=True)


def main(argv=None) -> int:
    configure()  # the process's environment first (sens_core.environment)
    args = parse_args(argv)
    for problem in params_problems(args.params):  # ROS itself ignores an unknown key
        _say(f"warning: {args.params}: {problem}")
    try:
        children = stack(StackConfig.of(args), prefixes())
    except FileNotFoundError as err:
        print(f"sens-bringup: error: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    t0 = time.monotonic()
    if not args.no_compile:
        uncertain = planner_uncertain(args.params)
        compensate = args.friction_compensation
        code = compile_arm(args.robot, uncertain, stop, args.stop_timeout, compensate)
        if code is not None:
            return code
    supervisor = Supervisor(children, child_env(), args.stop_timeout)
    supervisor.start()
    code = 0
    try:
        missing, nodes = wait_ready(
            args.ready_timeout,
            lambda: stop.is_set() or supervisor.exited() is not None,
            nodes=[child.name for child in children],
            reset_sim=args.plant == "sim" and args.mode == "realtime",
        )
        if not stop.is_set() and supervisor.exited() is None:
            if missing:
                _say(f"not ready after {args.ready_timeout:.0f} s: {', '.join(missing)} missing")
                code = 1
            else:
                _say(
                    f"ready in {time.monotonic() - t0:.1f} s (robot {args.robot}, plant "
                    f"{args.plant}, mode "
                    f"{args.mode}, parameters {args.params})"
                )
                for child in children:
                    _say(f"  {child.name:<16} pid {child.pid:<8} {child.argv[0]}")
                _say(f"  nodes: {' '.join(nodes)}")
                while not stop.is_set() and supervisor.exited() is None:
                    stop.wait(0.1)
        ended = supervisor.exited()
        if ended is not None and not stop.is_set():
            _say(f"{ended.name} ended with exit code {ended.process.returncode}: stopping all")
            code = 1
    finally:
        codes = supervisor.stop()
    failed = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
    if supervisor.killed:
        _say(f"killed after {args.stop_timeout:.0f} s: {', '.join(supervisor.killed)}")
    if failed or supervisor.killed:
        code = 1
    _say("stopped: " + ", ".join(f"{n} {c}" for n, c in codes.items()))
    return code


if __name__ == "__main__":
    sys.exit(main())
