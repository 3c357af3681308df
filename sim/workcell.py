"""The simulated workcell: the one owner of MjModel/MjData for one object.

Frames: world z up, table top z = 0. Poses are (x, y, z, psi) of the TCP (plug tip),
metres/radians. The socket pose is (x, y, z_top, yaw) of the hole axis on the top face.
Nothing here knows about files, torch or the web: callers drive it through `teleport`,
`step`, `move_to`, `render` and the ground-truth queries.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim import panda
from sim.geometry import hole_polygon, plug_anchor_mm
from sim.kinematics import PandaKinematics
from sim.objects import ObjectSpec
from sim.pose import wrap_angle
from sim.render import DualViewRenderer
from sim.scene import (CAMERA_NAMES, N_DISTRACTOR_SLOTS, TOUCH_WINDOW_S, WorkcellConfig, build_mjcf,
                       effective_spec)

log = logging.getLogger(__name__)


_RESET_WARNINGS = ((mujoco.mjtWarning.mjWARN_BADQPOS, "qpos"), (mujoco.mjtWarning.mjWARN_BADQVEL, "qvel"),
                   (mujoco.mjtWarning.mjWARN_BADQACC, "qacc"))


class SimulationDiverged(RuntimeError):
    """Physics blew up repeatedly even after restoring the last healthy state."""


@dataclass
class DivergenceEvent:
    t_sim: float
    reason: str


@dataclass
class StepInfo:
    p_cmd: np.ndarray      # (4,) commanded TCP pose after speed limiting and compliance
    p_meas: np.ndarray     # (4,) measured TCP pose
    contact: bool


@dataclass
class MoveResult:
    reached: bool
    ticks: int
    t_sim: float
    p_meas: np.ndarray
    contact_ticks: int = 0


@dataclass
class _Ids:
    tcp_body: int
    socket_mocap: int
    socket_body: int
    plug_geoms: np.ndarray
    robot_geoms: np.ndarray
    socket_geoms: np.ndarray
    table_geom: int
    distractor_mocap: list[int] = field(default_factory=list)
    distractor_geoms: list[int] = field(default_factory=list)
    arm_qadr: np.ndarray = field(default_factory=lambda: np.arange(7))
    arm_dadr: np.ndarray = field(default_factory=lambda: np.arange(7))


def integrate_xyyaw(integ: np.ndarray, e: np.ndarray, gain_dt: float, *, bound_m: float = 0.003,
                    bound_rad: float = 0.003) -> np.ndarray:
    """One step of an integral term on an (x, y, yaw) error (m, m, rad), each component
    bounded (default ±3 mm / ±3 mrad) so a blocked tip cannot wind it up."""
    b = np.array([bound_m, bound_m, bound_rad])
    return np.clip(integ + gain_dt * e, -b, b)


class Workcell:
    """Panda + plug + socket + distractors + two wrist cameras, for one object."""

    def __init__(self, spec: ObjectSpec, cfg: WorkcellConfig | None = None, seed: int = 0, *,
                 socket_spec: ObjectSpec | None = None):
        """spec: the plug/socket pair. socket_spec: use another object's socket (a
        mismatched pair, to show collisions are real); goals and success refer to it."""
        self.cfg = cfg or WorkcellConfig()
        self.spec_file = spec
        self.plug_spec = effective_spec(spec, self.cfg)
        self.spec = effective_spec(socket_spec or spec, self.cfg)
        self.seed = seed
        self.xml = build_mjcf(spec, self.cfg, seed, socket_spec=socket_spec)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.kin = PandaKinematics(build_mjcf(spec, self.cfg, seed, arm_only=True))
        self.hole_mm = hole_polygon(self.spec)
        # The point of the plug that success tests against the hole: the plug axis, or a
        # point of the material when the axis lies outside it (SPEC §3, an L held at its notch).
        self._anchor_mm = plug_anchor_mm(self.plug_spec)
        self.depth_m = self.spec.socket.depth_mm / 1000.0
        self.symmetry = self.spec.symmetry
        m = self.model
        gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
        bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        robot_bodies = {bid(n) for n in ["link0", *panda.ARM_BODIES, "left_finger", "right_finger", "tcp"]}
        plug = np.array([i for i in range(m.ngeom) if m.geom_bodyid[i] == bid("tcp")])
        robot = np.array([i for i in range(m.ngeom) if m.geom_bodyid[i] in robot_bodies])
        sock_b = bid("socket")
        self.ids = _Ids(
            tcp_body=bid("tcp"), socket_body=sock_b, socket_mocap=int(m.body_mocapid[sock_b]),
            plug_geoms=plug, robot_geoms=robot,
            socket_geoms=np.array([i for i in range(m.ngeom) if m.geom_bodyid[i] == sock_b]),
            table_geom=gid("table"),
            distractor_mocap=[int(m.body_mocapid[bid(f"distractor{k}")]) for k in range(N_DISTRACTOR_SLOTS)],
            distractor_geoms=[gid(f"distractor{k}") for k in range(N_DISTRACTOR_SLOTS)],
            arm_qadr=np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
                               for n in panda.JOINT_NAMES]),
            arm_dadr=np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
                               for n in panda.JOINT_NAMES]))
        self._is_plug = np.zeros(m.ngeom, bool)
        self._is_plug[plug] = True
        self._is_robot = np.zeros(m.ngeom, bool)
        self._is_robot[robot] = True
        self.n_sub = max(1, int(round(self.cfg.ctrl_dt / m.opt.timestep)))
        self.q_cmd = panda.Q_NOMINAL.copy()
        self.p_cmd = np.zeros(4)
        self._track_bias = np.zeros(3)      # x, y, yaw correction of the tracking loop (m, rad)
        self.divergences: list[DivergenceEvent] = []
        self._last_contact_t = -1.0
        self._good_state: np.ndarray | None = None
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._renderer: DualViewRenderer | None = None
        self._seg_renderer: mujoco.Renderer | None = None
        self.n_distractors = 0
        self._base_appearance()
        self.set_socket_pose(np.array([0.55, 0.0, self.spec.socket.outer_mm[2] / 1000.0, 0.0]))
        self.teleport(self.goal_true() + np.array([0.0, 0.0, 0.08, 0.0]))

    # ------------------------------------------------------------------ ground truth
    @property
    def socket_pose(self) -> np.ndarray:
        """(4,) ground-truth socket pose (x, y, z_top, yaw) in the world."""
        return self._socket_pose.copy()

    def goal_true(self) -> np.ndarray:
        """(4,) TCP pose with the plug fully mated: tip on the hole floor, yaw aligned."""
        s = self._socket_pose
        return np.array([s[0], s[1], s[2] - self.depth_m, s[3]])

    def goal_near(self, goal: np.ndarray, psi_ref: float) -> np.ndarray:
        """The goal with its yaw replaced by the symmetry-equivalent one nearest psi_ref."""
        g = np.array(goal, dtype=float)
        g[3] = psi_ref + float(wrap_angle(g[3] - psi_ref, self.symmetry)) if self.symmetry else psi_ref
        return g

    def tcp_pose(self) -> np.ndarray:
        """(4,) measured TCP pose (x, y, z, psi): the label source, never the command."""
        b = self.ids.tcp_body
        R = self.data.xmat[b]
        return np.array([*self.data.xpos[b], math.atan2(R[3], R[0])])

    def tcp_in_socket(self) -> np.ndarray:
        """(3,) the plug tip in the socket frame (m): z < 0 is below the top face."""
        s = self._socket_pose
        d = self.data.xpos[self.ids.tcp_body] - np.array([s[0], s[1], s[2]])
        c, sn = math.cos(s[3]), math.sin(s[3])
        return np.array([c * d[0] + sn * d[1], -sn * d[0] + c * d[1], d[2]])

    def insertion_depth_mm(self) -> float:
        """How far (mm) the tip is below the socket top face (negative: above it)."""
        return float(-self.tcp_in_socket()[2] * 1000.0)

    def axis_error_mm(self) -> float:
        """Horizontal distance (mm) between the plug axis and the hole axis."""
        p = self.tcp_in_socket()
        return float(math.hypot(p[0], p[1]) * 1000.0)

    def axis_in_hole(self) -> bool:
        """Whether the plug is over the hole: its anchor (the plug axis, or a point of the
        material where the axis lies outside it), carried by the plug's x, y, yaw in the
        socket frame, lies inside the hole."""
        from shapely.geometry import Point

        p = self.tcp_in_socket() * 1000.0
        ax, ay = self._anchor_mm
        if ax or ay:
            d = self.tcp_pose()[3] - self._socket_pose[3]
            c, sn = math.cos(d), math.sin(d)
            p = np.array([p[0] + c * ax - sn * ay, p[1] + sn * ax + c * ay])
        return bool(self.hole_mm.contains(Point(p[0], p[1])))

    def success(self) -> bool:
        """SPEC §2: tip at least 80 % of the depth below the top face, axis inside the hole."""
        return self.insertion_depth_mm() >= 0.8 * self.spec.socket.depth_mm and self.axis_in_hole()

    def contacts(self) -> list[tuple[str, str, float]]:
        """(robot geom, other geom, normal force N) for every contact touching the robot."""
        out = []
        m, d = self.model, self.data
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom1, c.geom2
            if self._is_robot[g1] == self._is_robot[g2]:
                continue
            f6[:] = 0.0
            if c.exclude == 0:       # in-gap contacts (touching, not pressing) carry no force
                mujoco.mj_contactForce(m, d, i, f6)
            a, b = (g1, g2) if self._is_robot[g1] else (g2, g1)
            out.append((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, a) or str(a),
                        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, b) or str(b), float(f6[0])))
        return out

    def in_contact(self) -> bool:
        """True when the plug (or a finger) touches anything outside the robot now, or did
        within the last TOUCH_WINDOW_S of simulated time (a debounced contact sensor)."""
        if self._contact_now():
            self._last_contact_t = float(self.data.time)
            return True
        return float(self.data.time) - self._last_contact_t <= TOUCH_WINDOW_S + 1e-9

    def _contact_now(self) -> bool:
        d = self.data
        if d.ncon == 0:
            return False
        g1 = d.contact.geom1[: d.ncon]
        g2 = d.contact.geom2[: d.ncon]
        return bool(np.any(self._is_robot[g1] != self._is_robot[g2]))

    # ----------------------------------------------------------------- scene changes
    def set_socket_pose(self, pose: np.ndarray) -> None:
        """Move the socket (x, y, z_top, yaw); z_top is normally the block height."""
        self._socket_pose = np.array(pose, dtype=float)
        k = self.ids.socket_mocap
        self.data.mocap_pos[k] = self._socket_pose[:3]
        half = self._socket_pose[3] / 2
        self.data.mocap_quat[k] = [math.cos(half), 0.0, 0.0, math.sin(half)]
        mujoco.mj_forward(self.model, self.data)

    def sample_socket_pose(self, rng: np.random.Generator) -> np.ndarray:
        """A socket pose in the workspace of SPEC §2 with a yaw the wrist reaches."""
        x = rng.uniform(*self.cfg.socket_x)
        y = rng.uniform(*self.cfg.socket_y)
        n = self.symmetry
        # n = 1 and round: +-90 deg keeps joint 7 clear of its limits with the +-40 deg
        # start offsets of the evaluation; n >= 2: the symmetry covers the rest.
        yaw = rng.uniform(-math.pi / n, math.pi / n) if n >= 2 else rng.uniform(-math.pi / 2, math.pi / 2)
        return np.array([x, y, self.spec.socket.outer_mm[2] / 1000.0, yaw])

    def shuffle_distractors(self, rng: np.random.Generator, n: int | None = None) -> int:
        """Place n (default: drawn from cfg.distractors) distractors around the socket.

        They sit on the table outside the socket block, 1.5-9 cm from its edge, not
        overlapping each other; unused slots are parked far away.
        """
        lo, hi = self.cfg.distractors
        n = int(rng.integers(lo, hi + 1)) if n is None else int(n)
        s = self._socket_pose
        half_diag = 0.5e-3 * math.hypot(*self.spec.socket.outer_mm[:2])
        placed: list[np.ndarray] = []
        m = self.model
        for k in range(N_DISTRACTOR_SLOTS):
            mk = self.ids.distractor_mocap[k]
            if k >= n:
                self.data.mocap_pos[mk] = [3.0 + k, 3.0, -1.0]
                continue
            r_obj = float(m.geom_rbound[self.ids.distractor_geoms[k]])
            for _ in range(50):
                ang = rng.uniform(-math.pi, math.pi)
                r = half_diag + r_obj + rng.uniform(0.012, 0.09)
                p = s[:2] + r * np.array([math.cos(ang), math.sin(ang)])
                if all(np.linalg.norm(p - q) > 0.045 for q in placed):
                    break
            placed.append(p)
            self.data.mocap_pos[mk] = [p[0], p[1], 0.0]
            yaw = rng.uniform(-math.pi, math.pi)
            self.data.mocap_quat[mk] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
        self.n_distractors = n
        mujoco.mj_forward(self.model, self.data)
        return n

    def _base_appearance(self) -> None:
        m = self.model
        self._cam_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in CAMERA_NAMES]
        self._base = {"light_diffuse": m.light_diffuse.copy(), "light_pos": m.light_pos.copy(),
                      "light_dir": m.light_dir.copy(), "mat_rgba": m.mat_rgba.copy(),
                      "geom_rgba": m.geom_rgba.copy(), "cam_pos": m.cam_pos.copy(),
                      "cam_quat": m.cam_quat.copy()}
        self.scene_extras: dict = {}     # per-scene draws beyond the socket (camera jitter, colours)

    def jitter_cameras(self, rng: np.random.Generator) -> dict:
        """Move each wrist camera's mount by up to cfg.cam_jitter_mm (each axis) and turn
        it by up to cfg.cam_jitter_deg about a random axis, from its nominal pose (hand
        frame). Returns the offsets drawn (mm, deg), per camera."""
        m, b, cfg = self.model, self._base, self.cfg
        out = {}
        for name, c in zip(CAMERA_NAMES, self._cam_ids):
            dp = rng.uniform(-1.0, 1.0, size=3) * cfg.cam_jitter_mm / 1000.0
            axis = rng.normal(size=3)
            axis /= max(np.linalg.norm(axis), 1e-12)
            ang = math.radians(cfg.cam_jitter_deg) * rng.uniform(0.0, 1.0)
            dq = np.array([math.cos(ang / 2), *(math.sin(ang / 2) * axis)])
            q = np.zeros(4)
            mujoco.mju_mulQuat(q, dq, b["cam_quat"][c])
            m.cam_pos[c] = b["cam_pos"][c] + dp
            m.cam_quat[c] = q / np.linalg.norm(q)
            out[name] = {"dpos_mm": (dp * 1000).round(3).tolist(), "rot_deg": round(math.degrees(ang), 3),
                         "axis": axis.round(4).tolist()}
        return out

    def randomize_object_colors(self, rng: np.random.Generator) -> dict:
        """Plug and housing colours over the whole hue range, with a random saturation
        and value (training only: cfg.object_colors == "random")."""
        import colorsys

        m = self.model
        out = {}
        for key, geoms in (("plug_rgb", self.ids.plug_geoms), ("housing_rgb", self.ids.socket_geoms)):
            h, sat, val = rng.uniform(0, 1), rng.uniform(0.0, 1.0), rng.uniform(0.12, 0.95)
            rgb = colorsys.hsv_to_rgb(h, sat, val)
            for g in geoms:
                m.geom_rgba[g, :3] = rgb
            out[key] = [round(x, 3) for x in rgb]
        return out

    def randomize_appearance(self, rng: np.random.Generator) -> dict:
        """Table colour/texture tint, light intensities and directions, distractor colours.

        The plug and socket keep the colours of their object file: a user's object must
        look like itself.
        """
        m = self.model
        b = self._base
        out = {}
        mat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, "table_mat")
        tint = rng.uniform(0.35, 1.6, size=3).clip(0, 1.6)
        m.mat_rgba[mat, :3] = np.clip(tint * rng.uniform(0.5, 1.0), 0.05, 1.0)
        m.mat_texrepeat[mat] = rng.uniform(2, 12, size=2)
        out["table_rgba"] = m.mat_rgba[mat].round(3).tolist()
        for i in range(m.nlight):
            m.light_diffuse[i] = b["light_diffuse"][i] * rng.uniform(0.4, 1.6)
            m.light_pos[i] = b["light_pos"][i] + rng.uniform(-0.3, 0.3, size=3)
            dvec = b["light_dir"][i] + rng.uniform(-0.4, 0.4, size=3)
            dvec[2] = -abs(dvec[2]) - 0.2
            m.light_dir[i] = dvec / np.linalg.norm(dvec)
        out["light_diffuse"] = m.light_diffuse.round(3).tolist()
        for g in self.ids.distractor_geoms:
            m.geom_rgba[g] = [*rng.uniform(0.05, 1.0, size=3), 1.0]
        return out

    def randomize(self, rng: np.random.Generator, *, socket: bool = True) -> dict:
        """A fresh random scene: socket pose, distractors and appearance. Returns what was drawn."""
        info = {}
        if socket:
            self.set_socket_pose(self.sample_socket_pose(rng))
        info["socket_pose"] = self._socket_pose.round(5).tolist()
        info["n_distractors"] = self.shuffle_distractors(rng)
        if self.cfg.randomize_appearance:
            info.update(self.randomize_appearance(rng))
        # Drawn last and only when enabled, so scenes without them keep their random stream.
        extras = {}
        if self.cfg.object_colors == "random":
            extras["object_colors"] = self.randomize_object_colors(rng)
        if self.cfg.cam_jitter_mm > 0 or self.cfg.cam_jitter_deg > 0:
            extras["camera_jitter"] = self.jitter_cameras(rng)
        self.scene_extras = extras
        info.update(extras)
        return info

    # ----------------------------------------------------------------------- motion
    def teleport(self, pose: np.ndarray) -> bool:
        """Put the arm at rest with the TCP at pose (reset, not motion). Returns IK success."""
        res = self.kin.solve(pose, self.q_cmd if np.any(self.q_cmd) else panda.Q_NOMINAL)
        if not res.ok:
            res2 = self.kin.solve(pose, panda.Q_NOMINAL)
            res = res2 if res2.pos_err_m < res.pos_err_m else res
        d = self.data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self.ids.arm_qadr] = res.q
        d.ctrl[:7] = res.q
        d.ctrl[7:] = 0.0
        d.act[:] = 0.0 if self.model.na else d.act
        self.q_cmd = res.q.copy()
        self._last_contact_t = -1.0
        mujoco.mj_forward(self.model, d)
        self.p_cmd = self.tcp_pose()
        self.p_cmd[3] = pose[3]          # keep the caller's yaw branch (continuity)
        self._track_bias[:] = 0.0
        self._good_state = self._get_state()
        return res.ok

    def _get_state(self) -> np.ndarray:
        st = np.empty(mujoco.mj_stateSize(self.model, self._state_spec))
        mujoco.mj_getState(self.model, self.data, st, self._state_spec)
        return st

    def _diverged(self) -> str | None:
        d = self.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "non-finite state"
        if np.abs(d.qvel).max() > 100.0:
            return f"joint speed {np.abs(d.qvel).max():.0f} rad/s"
        # MuJoCo answers a bad state by silently resetting to qpos0: catch its warnings.
        for w, what in _RESET_WARNINGS:
            if d.warning[w].number > 0:
                return f"non-finite or huge {what} (MuJoCo reset the state)"
        return None

    def step(self, p_target: np.ndarray, *, max_lin_speed: float | None = None,
             ctrl_dt: float | None = None, track: bool = True) -> StepInfo:
        """One control tick: move the command towards p_target at bounded speed, IK, servo.

        ctrl_dt overrides the tick length (free-space sweeps use a coarser one).
        Tracking (cfg.track_gain > 0 and track): once the command has arrived at p_target
        in x, y and yaw, the measured tip's x, y, yaw error is integrated into the IK
        target, so the tip ends where it was sent even while pressed onto a surface
        (the bare servo leans it sideways by about the push depth). track=False runs the
        bare servo (and clears the correction), for callers with their own outer loop.
        Compliance: the commanded tip never runs more than cfg.max_push_m below the
        measured tip, so pushing into a surface saturates at a bounded force instead of
        winding up. Yaw targets are continuous (not wrapped) angles.
        """
        cfg = self.cfg
        dt = cfg.ctrl_dt if ctrl_dt is None else ctrl_dt
        n_sub = self.n_sub if ctrl_dt is None else max(1, int(round(dt / self.model.opt.timestep)))
        v = cfg.max_lin_speed if max_lin_speed is None else max_lin_speed
        p_meas = self.tcp_pose()
        d = np.asarray(p_target, dtype=float) - self.p_cmd
        lin = float(np.linalg.norm(d[:3]))
        if lin > v * dt:
            d[:3] *= v * dt / lin
        d[3] = float(np.clip(d[3], -cfg.max_yaw_speed * dt, cfg.max_yaw_speed * dt))
        self.p_cmd = self.p_cmd + d
        self.p_cmd[2] = max(self.p_cmd[2], p_meas[2] - cfg.max_push_m)
        ik_target = self.p_cmd
        if track and cfg.track_gain > 0:
            # Integrating only after arrival keeps a command in transit from winding it up.
            if math.hypot(d[0], d[1]) < 1e-7 and abs(d[3]) < 1e-7:
                e = self.p_cmd - p_meas
                n = math.hypot(e[0], e[1])
                if cfg.track_deadband_m > 0:
                    e[:2] *= max(0.0, n - cfg.track_deadband_m) / n if n > 0 else 0.0
                self._track_bias = integrate_xyyaw(self._track_bias, e[[0, 1, 3]], cfg.track_gain * dt,
                                                   bound_m=0.005, bound_rad=0.01)
            b = self._track_bias
            ik_target = self.p_cmd + np.array([b[0], b[1], 0.0, b[2]])
        else:
            self._track_bias[:] = 0.0
        res = self.kin.solve(ik_target, self.q_cmd, max_iter=8)
        # Velocity feed-forward: MuJoCo's position servo damps -kv*qdot, which at the
        # command's speed lags kv/kp*qdot behind (mm of lateral error at 3 cm/s).
        # Shifting the reference by kv/kp*qdot_ref turns it into kp*e + kv*(qdot_ref - qdot).
        qdot_ref = (res.q - self.q_cmd) / dt
        self.q_cmd = res.q
        self.data.ctrl[:7] = res.q + cfg.kv_ratio * qdot_ref
        for _ in range(n_sub):     # one step at a time: every contact sets the touch clock
            mujoco.mj_step(self.model, self.data)
            if self.data.ncon and self._contact_now():
                self._last_contact_t = float(self.data.time)
        reason = self._diverged()
        if reason is not None:
            self._recover(reason)
        else:
            self._good_state = self._get_state()
        return StepInfo(p_cmd=self.p_cmd.copy(), p_meas=self.tcp_pose(), contact=self.in_contact())

    def _recover(self, reason: str) -> None:
        ev = DivergenceEvent(t_sim=float(self.data.time), reason=reason)
        self.divergences.append(ev)
        log.warning("simulation diverged at t=%.3f s (%s): restored the last healthy state",
                    ev.t_sim, reason)
        recent = [e for e in self.divergences if ev.t_sim - e.t_sim < 0.5]
        if len(recent) >= 3 or self._good_state is None:
            raise SimulationDiverged(f"simulation diverged {len(recent)} times within 0.5 s "
                                     f"(last: {reason}) at t={ev.t_sim:.3f} s")
        mujoco.mj_setState(self.model, self.data, self._good_state, self._state_spec)
        for w, _ in _RESET_WARNINGS:
            self.data.warning[w].number = 0
        self.data.qvel[:] = 0.0
        self.q_cmd = self.data.qpos[self.ids.arm_qadr].copy()
        self.data.ctrl[:7] = self.q_cmd
        self.p_cmd = self.tcp_pose()
        self._track_bias[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def move_to(self, p_target: np.ndarray, *, tol_m: float = 0.001, tol_rad: float = 0.01,
                timeout_s: float = 5.0, on_tick=None, stop_on_contact: bool = False,
                max_lin_speed: float | None = None) -> MoveResult:
        """Follow a straight TCP waypoint at bounded speed until the measured pose is within
        tolerance (or timeout). on_tick(StepInfo) -> bool stops early when it returns True."""
        p_target = np.asarray(p_target, dtype=float)
        ticks = contact_ticks = 0
        t0 = self.data.time
        reached = False
        while self.data.time - t0 < timeout_s:
            info = self.step(p_target, max_lin_speed=max_lin_speed)
            ticks += 1
            contact_ticks += info.contact
            if on_tick is not None and on_tick(info):
                break
            if stop_on_contact and info.contact:
                break
            e = p_target - info.p_meas
            if np.linalg.norm(e[:3]) < tol_m and abs(e[3]) < tol_rad:
                reached = True
                break
        return MoveResult(reached=reached, ticks=ticks, t_sim=float(self.data.time - t0),
                          p_meas=self.tcp_pose(), contact_ticks=contact_ticks)

    # -------------------------------------------------------------------- cameras
    def _scene_option(self) -> mujoco.MjvOption:
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 1
        opt.geomgroup[3] = 0   # arm links: the wrist cameras do not see them (and it is 10x faster)
        opt.geomgroup[4] = 0   # hand collision box
        return opt

    def renderer(self, size: int | None = None) -> DualViewRenderer:
        s = size or self.cfg.image_size
        if self._renderer is None or self._renderer.size != s:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = DualViewRenderer(self.model, s, CAMERA_NAMES, self._scene_option())
        return self._renderer

    def render(self, size: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Both wrist views, RGB uint8 (H, W, 3) each, cam 0 = wrist_a, cam 1 = wrist_b."""
        return self.renderer(size).render(self.data)

    def socket_pixels(self, size: int | None = None) -> tuple[int, int]:
        """Number of pixels showing the socket in each wrist view (segmentation render)."""
        s = size or self.cfg.image_size
        if self._seg_renderer is None or self._seg_renderer.width != s:
            self._seg_renderer = mujoco.Renderer(self.model, height=s, width=s)
            self._seg_renderer.enable_segmentation_rendering()
        r = self._seg_renderer
        sock = set(self.ids.socket_geoms.tolist())
        counts = []
        for cam in CAMERA_NAMES:
            r.update_scene(self.data, camera=cam, scene_option=self._scene_option())
            seg = r.render()
            ids = seg[..., 0][seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)]
            counts.append(int(np.isin(ids, list(sock)).sum()))
        return counts[0], counts[1]

    def close(self) -> None:
        for r in (self._renderer, self._seg_renderer):
            if r is not None:
                r.close()
        self._renderer = self._seg_renderer = None
