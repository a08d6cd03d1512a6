"""Start and stop `wamd`, the real-time controller process (thesis §3.1).

`wamd` is a C++ executable installed with the package (control/wamd). This
module writes what it needs from the robot description — the URDF, the
gains of Table B.3, the transmission, home — into a config file, starts it,
and reads its JSON statistics lines.

>>> with Wamd(WamdConfig(can="cannelloni:127.0.0.1:20001:127.0.0.1:20000")) as d:  # doctest: +SKIP
...     client = WamUdpClient(ClientConfig(controller=d.config.listen_address))
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sysconfig
import tempfile
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import BridgeError
import wamctl
from wam_description import load
from wam_description.geometry import collision_capsules
from wam_description.urdf import to_urdf

say = logging.getLogger("wam").info   # status lines: the program's voice (wam_env.cli; --quiet hides them)


class WamdError(BridgeError):
    """wamd refused to start or exited with an error (its message is included)."""


def installed_executable(name: str) -> Path:
    """A program built with the controller core (``wamd``, ``wamemu``) where it was installed."""
    for base in (Path(wamctl.__file__).parent, Path(sysconfig.get_paths()["purelib"]) / "wamctl"):
        exe = base / "bin" / name
        if exe.exists():
            return exe
    raise WamdError(f"{name} is not installed (pip install . builds it with the controller core)")


def wamd_path() -> Path:
    """The installed wamd executable."""
    return installed_executable("wamd")


def properties_csv() -> Path:
    return Path(str(resources.files("wam_bridge").joinpath("data", "barrett_property_ids.csv")))


@dataclass
class WamdConfig:
    """What wamd is told; every field maps to one `wamd --help` option."""

    arm: str = "wam4"
    can: str = "cannelloni:127.0.0.1:20001:127.0.0.1:20000"
    rate_hz: float = 500.0
    listen: str = "127.0.0.1:0"      # port 0 is not allowed by wamd: a free port is picked here
    peers: str = "127.0.0.1"
    feedback: str = ""               # default: the owner (the client whose packet opened the session)
    observers: str = ""              # HOST:PORT,... that get feedback copies
    # wamd's watchdog on streaming modes (0 = off); 0.1 s is wamd's own default
    command_timeout_s: float = 0.1
    can_timeout_ticks: int = 25
    duration_s: float = 0.0
    stats_every_s: float = 1.0
    realtime: str = "try"
    wait_active_s: float = 30.0
    override_home: bool = False
    override_firmware: bool = False
    hand_port: str = ""
    friction_comp: bool = False
    inertia_ff: bool = True
    estimator: str = "backward_euler"
    # a URDF to use instead of the description's, e.g. the identification's
    # gravity_adjusted.urdf (wam identify gravity): the controller's model
    urdf: str = ""
    # declared obstacles (wam_description.scene.BoxObstacle or anything with name,
    # center, half, yaw; base frame, m, rad): every link keeps the
    # description's obstacle_margin from them (§4.1 "Object Avoidance")
    obstacles: tuple = ()
    # shared-key authentication (wam_bridge.auth): every packet from beyond
    # loopback (and from loopback too with auth_loopback) must be signed
    auth_key_file: str = ""
    auth_loopback: bool = False
    extra: dict[str, str] = field(default_factory=dict)
    # CPUs to pin the process to (None: any). Not a wamd option: set on the
    # started process (sched_setaffinity), as one pins a daemon with taskset.
    cpus: tuple[int, ...] | None = None

    @property
    def listen_address(self) -> tuple[str, int]:
        host, port = self.listen.rsplit(":", 1)
        return host, int(port)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free now (for a peer to bind next)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def csv(values) -> str:
    """A wamd option's comma-separated numbers."""
    return ",".join(repr(float(x)) for x in np.ravel(values))


def limit_options(robot) -> dict[str, str]:
    """wamd's command bounds from the description ([controller.limits], acceleration_max)."""
    lim, g = robot.limits, robot.gains
    return {"a-max": csv(lim.acceleration), "j-max": csv(lim.jerk), "tool-v-max": repr(lim.tool_speed),
            "tool-a-max": repr(lim.tool_acceleration), "tool-j-max": repr(lim.tool_jerk),
            "tool-w-max": repr(lim.rotation_speed), "tool-alpha-max": repr(lim.rotation_acceleration),
            "tool-rot-j-max": repr(lim.rotation_jerk), "torque-rate-max": repr(lim.torque_rate),
            "speed-governor": repr(lim.speed_governor), "kp-max": csv(lim.gain_factor * g.kp),
            "ki-max": csv(lim.gain_factor * g.ki), "kd-max": csv(lim.gain_factor * g.kd)}


def capsule_option(robot) -> str:
    """wamd's --capsules: the description's link envelopes (collision_capsules)."""
    return ";".join(f"{c.link}:{csv((*c.a, *c.b, c.radius))}" + (":hand" if c.hand else "")
                    for c in collision_capsules(robot))


def obstacle_option(obstacles) -> str:
    """wamd's --obstacles: NAME:cx,cy,cz,hx,hy,hz,yaw[:target];..."""
    out = []
    for o in obstacles:
        target = ":target" if getattr(o, "grasp_target", False) else ""
        out.append(f"{o.name}:{csv((*o.center, *o.half, getattr(o, 'yaw', 0.0)))}{target}")
    return ";".join(out)


def write_config(cfg: WamdConfig, directory: Path) -> Path:
    """URDF + key = value config for `wamd --config`, from the description."""

    robot = load(cfg.arm)
    directory.mkdir(parents=True, exist_ok=True)
    if cfg.urdf:
        urdf = Path(cfg.urdf).resolve()
        try:
            model = wamctl.ArmModel.from_urdf_xml(urdf.read_text())
        except (OSError, ValueError, RuntimeError) as e:
            raise WamdError(f"--urdf {cfg.urdf}: not a usable robot URDF ({e})") from e
        if model.dof != robot.dof:
            raise WamdError(f"--urdf {cfg.urdf}: {model.dof} joints, but the {cfg.arm} arm has {robot.dof}")
    else:
        urdf = directory / f"{cfg.arm}.urdf"
        urdf.write_text(to_urdf(robot))
    g = robot.gains
    opts = {
        "urdf": str(urdf), "properties": str(properties_csv()), "can": cfg.can, "rate": repr(cfg.rate_hz),
        "listen": cfg.listen, "peers": cfg.peers, "command-timeout": repr(cfg.command_timeout_s),
        "can-timeout-ticks": str(cfg.can_timeout_ticks), "duration": repr(cfg.duration_s),
        "stats-every": repr(cfg.stats_every_s), "realtime": cfg.realtime, "wait-active": repr(cfg.wait_active_s),
        "override-home": "1" if cfg.override_home else "0",
        "override-firmware": "1" if cfg.override_firmware else "0",
        "kp": csv(g.kp), "ki": csv(g.ki), "kd": csv(g.kd), "pid-limit": csv(g.pid_limit),
        "integral-limit": csv(g.integral_limit),
        "fc": csv([l.coulomb for l in robot.links]), "fv": csv([l.viscous for l in robot.links]),
        "friction-comp": "1" if cfg.friction_comp else "0", "inertia-ff": "1" if cfg.inertia_ff else "0",
        "vl1": repr(robot.safety["vl1"]), "vl2": repr(robot.safety["vl2"]),
        **limit_options(robot),
        "table-z": repr(robot.safety["table_z"]), "table-margin": repr(robot.safety["table_margin"]),
        "capsules": capsule_option(robot), "obstacle-margin": repr(robot.safety["obstacle_margin"]),
        "tracking-tolerance": repr(robot.safety["tracking_tolerance"]),
        "home": csv(robot.home), "j2mp": csv(robot.transmission.j2mp), "estimator": cfg.estimator,
    }
    if cfg.feedback:
        opts["feedback"] = cfg.feedback
    if cfg.observers:
        opts["observers"] = cfg.observers
    if cfg.obstacles:
        opts["obstacles"] = obstacle_option(cfg.obstacles)
    if cfg.auth_key_file:
        opts["auth-key-file"] = str(Path(cfg.auth_key_file).resolve())
        opts["auth-loopback"] = "1" if cfg.auth_loopback else "0"
    if cfg.hand_port:
        opts["hand-port"] = cfg.hand_port
    opts.update(cfg.extra)
    path = directory / "wamd.conf"
    path.write_text("# written by wam_bridge.wamd from the robot description\n" +
                    "".join(f"{k} = {v}\n" for k, v in opts.items()))
    return path


class Wamd:
    """A running wamd process; a context manager that stops it (SIGTERM)."""

    def __init__(self, config: WamdConfig | None = None, *, workdir: Path | None = None):
        self.config = config or WamdConfig()
        if self.config.listen.endswith(":0"):
            self.config.listen = f"{self.config.listen.rsplit(':', 1)[0]}:{free_udp_port()}"
        self._tmp = tempfile.TemporaryDirectory(prefix="wamd-") if workdir is None else None
        self.workdir = Path(self._tmp.name) if self._tmp else workdir
        self.config_path = write_config(self.config, self.workdir)
        self.proc: subprocess.Popen | None = None
        self.stats: list[dict] = []
        self.stderr_lines: list[str] = []
        self._threads: list[threading.Thread] = []

    def start(self) -> "Wamd":
        self.proc = subprocess.Popen([str(wamd_path()), "--config", str(self.config_path)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        if self.config.cpus:
            try:
                os.sched_setaffinity(self.proc.pid, set(self.config.cpus))
            except OSError as e:   # a CPU outside this process's set: run unpinned, and say so
                self.stderr_lines.append(f"wam_bridge: could not pin wamd to CPUs {self.config.cpus}: {e}")
        for stream, sink in ((self.proc.stdout, self._on_stdout), (self.proc.stderr, self.stderr_lines.append)):
            t = threading.Thread(target=self._pump, args=(stream, sink), daemon=True)
            t.start()
            self._threads.append(t)
        return self

    @staticmethod
    def _pump(stream, sink) -> None:
        for line in stream:
            sink(line.rstrip("\n"))

    def _on_stdout(self, line: str) -> None:
        try:
            self.stats.append(json.loads(line))
        except json.JSONDecodeError:
            self.stderr_lines.append(line)

    def wait_running(self, timeout: float = 30.0) -> None:
        """Until wamd reports it is running its loop; WamdError if it exits first."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any("running at" in l for l in self.stderr_lines):
                return
            if self.proc is not None and self.proc.poll() is not None:
                time.sleep(0.1)
                raise WamdError(f"wamd exited with {self.proc.returncode}: " + " | ".join(self.stderr_lines[-5:]))
            time.sleep(0.02)
        raise WamdError("wamd did not start its loop within %.0f s: %s" % (timeout, " | ".join(self.stderr_lines[-5:])))

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for t in self._threads:
            t.join(timeout=2)
        return self.proc.returncode

    @property
    def final_stats(self) -> dict | None:
        for s in reversed(self.stats):
            if s.get("wamd") == "exit":
                return s
        return self.stats[-1] if self.stats else None

    def __enter__(self) -> "Wamd":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()


def add_commands(subparsers) -> None:
    """`wam wamd`: run wamd with its configuration written from the robot description."""
    p = subparsers.add_parser(
        "wamd", help="run the real-time controller process (wamd) configured from the robot description",
        description="Write wamd's URDF and configuration from the robot description (Table B.3 gains, "
                    "transmission, home, safety limits) and run it in the foreground. Every wamd option "
                    "can be passed through with --set KEY=VALUE; `wam wamd --wamd-help` prints them.")
    p.add_argument("--arm", choices=("wam4", "wam7"), default="wam4")
    p.add_argument("--can", default=WamdConfig.can, help="socketcan:IFACE or cannelloni:LH:LP:PH:PP")
    p.add_argument("--rate", type=float, default=500.0, help="control rate, Hz")
    p.add_argument("--listen", default="127.0.0.1:5000", help="UDP command address")
    p.add_argument("--peers", default="127.0.0.1", help="comma-separated addresses allowed to command")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0 = until Ctrl-C)")
    p.add_argument("--urdf", default="", help="the controller's model instead of the description's, e.g. "
                                              "gravity_adjusted.urdf from `wam identify gravity`")
    p.add_argument("--workdir", type=Path, default=Path("out/wamd"), help="where the URDF and config are written")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="any other wamd option")
    p.add_argument("--wamd-help", action="store_true", help="print wamd's own option table and exit")
    p.set_defaults(func=_run_cli)


def _run_cli(args) -> int:
    if args.wamd_help:
        return subprocess.call([str(wamd_path()), "--help"])
    extra = {}
    for kv in args.set:
        if "=" not in kv:
            raise SystemExit(f"--set expects KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        extra[k.strip()] = v.strip()
    cfg = WamdConfig(arm=args.arm, can=args.can, rate_hz=args.rate, listen=args.listen, peers=args.peers,
                     duration_s=args.duration, urdf=args.urdf, extra=extra)
    path = write_config(cfg, args.workdir)
    say(f"wamd config: {path}")
    return subprocess.call([str(wamd_path()), "--config", str(path)])
