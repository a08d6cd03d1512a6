"""The arm half of the real calibration procedure (§3.2.3): move the WAM
through ``wamd`` to each configuration of the design and return once it is
there and still, so that :class:`~.sources.NatNetCalibrationSource` can read
the markers.

The moves are the thesis's joint-move packets (B.4.1: a synchronised
trapezoid in wamd's controller); arrival is judged from the feedback packets
(B.4.2) the UDP client captures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from wam_bridge.udp_protocol import ArmCommand

from .errors import CalibrationSourceError


@dataclass(frozen=True)
class ArmMoveConfig:
    """Speeds of the calibration moves and when a configuration counts as reached."""

    speed: float = 1.0          # rad/s, max joint speed
    accel: float = 3.0          # rad/s²
    # the joints move together (a synchronised trapezoid), so a long move of
    # several joints is slowed until Σ|q̇_i| · reach ≤ max_tool_speed: the
    # elbow and the tool stay well below the safety module's VL2 (2 m/s)
    max_tool_speed: float = 1.0  # m/s
    reach: float = 1.0           # m, shoulder to tool of the stretched 4-DOF arm (upper bound)
    tolerance: float = 0.003    # rad, every joint within this of the target
    still: float = 0.02         # rad/s, and every joint slower than this
    # A move fails when neither its plan nor the arm has advanced for
    # timeout_s (a refused command, a holding controller, no feedback), or
    # when it has run max_move_s in all. wamd advances the plan only on
    # ticks with every position reply, so a host that misses most ticks
    # (a loaded machine under the emulator) slows the move, not fails it.
    timeout_s: float = 20.0
    max_move_s: float = 120.0


class WamdArmMover:
    """``mover(q)``: command a joint move to ``q`` through ``client`` (a
    started :class:`~wam_bridge.client.WamUdpClient` talking to wamd) and
    block until the feedback says the arm is there and still.
    :class:`CalibrationSourceError` if it is not within the timeout (a refused
    command — wamd logs why — or a stopped controller)."""

    def __init__(self, client, config: ArmMoveConfig | None = None):
        self.client = client
        self.config = config or ArmMoveConfig()

    def __call__(self, q: np.ndarray) -> None:
        c = self.config
        q = np.asarray(q, dtype=float)
        n = len(q)
        speed = c.speed
        now = self.client.latest()
        if now is not None:
            dq = np.abs(q - np.asarray(now.packet.q[:n]))
            if dq.max() > 1e-9:
                speed = min(speed, c.max_tool_speed / (c.reach * dq.sum() / dq.max()))
        self.client.send_arm_command(ArmCommand.joint_move(q, [speed] * n, [c.accel] * n))
        start = progress_at = time.monotonic()
        last = None
        mark = None   # (plan point, distance to go) at the last progress
        while True:
            now = time.monotonic()
            if now - progress_at > c.timeout_s or now - start > c.max_move_s:
                break
            r = self.client.latest()
            if r is not None:
                last = r.packet
                to_go = float(np.abs(np.asarray(last.q[:n]) - q).max())
                if to_go < c.tolerance and np.abs(np.asarray(last.qd[:n])).max() < c.still:
                    self.client.drain()
                    return
                plan = np.asarray(last.qdes[:n])
                if (mark is None or np.abs(plan - mark[0]).max() > 1e-6
                        or to_go < mark[1] - c.tolerance / 10):
                    mark, progress_at = (plan, to_go), now
            time.sleep(0.01)
        # the trajectory's own point beside the measured one tells a stalled
        # plan (wamd holding) from an arm that does not follow it
        where = ("no feedback" if last is None else
                 f"at {np.round(last.q, 4).tolist()}, desired {np.round(last.qdes, 4).tolist()}, "
                 f"block {last.block}")
        waited = time.monotonic() - start
        why = (f"in {c.max_move_s:g} s" if waited > c.max_move_s else
               f"(no progress for {c.timeout_s:g} s, {waited:.1f} s after the command)")
        raise CalibrationSourceError(f"the arm did not reach {np.round(q, 4).tolist()} {why} "
                                     f"({where}); see wamd's log for a refused command")
