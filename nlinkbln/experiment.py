"""An experiment: every setting of one run in one object, with defaults per robot and TOML.

``Experiment.for_robot(spec)`` gives the paper's Section IV settings for ``paper-2dof`` and
generic defaults for any other robot (see :func:`generic_defaults`); ``to_toml`` /
``from_toml`` write and read the whole configuration, so a run can be repeated exactly.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._checks import positive_scalar
from ._serial import from_plain, to_plain
from .barrier import LogBarrier, Quadratic
from .controllers import CONTROLLERS, ModelBased, OutputFeedback, PDGravity, StateFeedback
from .controllers.base import Controller
from .deadzone import Deadzone, LinearDeadzone, NonlinearDeadzone
from .disturbance import Disturbance
from .exceptions import ConfigurationError
from .plant import Plant
from .rbf import RBFNetwork
from .robot import RobotModel, load_robot
from .simulate import DEFAULT_ATOL, DEFAULT_RTOL, INTEGRATORS
from .trajectory import Reference, Sinusoid

__all__ = ["Experiment", "generic_defaults"]

_TOP_KEYS = (
    "robot",
    "locked_joints",
    "duration",
    "integrator",
    "dt",
    "rtol",
    "atol",
    "q0",
    "dq0",
    "record_every",
    "controller",
    "deadzone",
    "disturbance",
    "damping",
    "saturation",
    "reference",
    "notes",
)


@dataclass
class Experiment:
    """Everything one run needs.

    Attributes:
        robot: Built-in name, example-robot-data name, or URDF path.
        locked_joints: Joints frozen (names, or name -> position).
        controller: A controller object.
        deadzone, disturbance, damping, saturation: The plant (see :class:`~nlinkbln.plant.Plant`).
        reference: The desired trajectory.
        duration: Simulated time [s].
        integrator: ``"adaptive"`` (error-controlled Dormand-Prince 5(4), the default) or
            ``"rk4"`` (fixed step dt); see :func:`~nlinkbln.simulate.simulate`.
        dt: RK4's step, or the adaptive integrator's first step [s].
        rtol, atol: The adaptive integrator's tolerances.
        q0, dq0: Initial state (None: on the reference, at rest).
        record_every: Keep every k-th step (None: every 1 ms).
        notes: Where the settings came from (free text, printed with the run). The values
            themselves are described by :meth:`describe`, computed from the fields, so an
            edited configuration is never described by stale numbers.
    """

    robot: str = "paper-2dof"
    locked_joints: Any = ()
    controller: Controller = field(default_factory=StateFeedback)
    deadzone: Deadzone = field(default_factory=NonlinearDeadzone)
    disturbance: Disturbance = field(default_factory=Disturbance.paper)
    damping: Any = True
    saturation: bool = True
    reference: Reference = field(default_factory=Sinusoid.paper)
    duration: float = 20.0
    integrator: str = "adaptive"
    dt: float = 1e-4
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    q0: Any = None
    dq0: Any = None
    record_every: int | None = None
    notes: str = ""

    def __post_init__(self) -> None:
        self.duration = positive_scalar("duration", self.duration)
        self.dt = positive_scalar("dt", self.dt)
        self.rtol = positive_scalar("rtol", self.rtol)
        self.atol = positive_scalar("atol", self.atol)
        if self.integrator not in INTEGRATORS:
            raise ConfigurationError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")
        if not isinstance(self.controller, Controller):
            raise ConfigurationError(f"controller must be a controller table with a type, got {self.controller!r}")
        if not isinstance(self.deadzone, Deadzone):
            raise ConfigurationError(f"deadzone must be a deadzone table with a type, got {self.deadzone!r}")
        if not isinstance(self.disturbance, Disturbance):
            raise ConfigurationError(f"disturbance must be a Disturbance table, got {self.disturbance!r}")
        if not isinstance(self.reference, Reference):
            raise ConfigurationError(f"reference must be a reference table with a type, got {self.reference!r}")
        if isinstance(self.locked_joints, str):
            self.locked_joints = (self.locked_joints,)

    # ------------------------------------------------------------- defaults
    @classmethod
    def for_robot(cls, spec: str, *, locked_joints: Any = (), controller: str = "state-feedback") -> Experiment:
        """The paper's settings for ``paper-2dof``; :func:`generic_defaults` for any other robot."""
        if controller not in CONTROLLERS:
            raise ConfigurationError(f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}")
        if spec == "paper-2dof" and not locked_joints:
            from .paper import INTEGRATOR

            ctrl = _paper_controller(controller)
            return cls(
                robot=spec,
                controller=ctrl,
                integrator=INTEGRATOR,
                notes="paper-2dof: the paper's Section IV settings, integrated as the reproduction is (RK4, dt = 1e-4)",
            )
        robot = load_robot(spec, locked_joints=locked_joints)
        return generic_defaults(robot, controller=controller)

    def describe(self) -> str:
        """One line naming the values this experiment runs with (gains, bound, plant, reference).

        Computed from the fields each time, so it matches a configuration edited in TOML.
        """
        c = self.controller
        gains = (
            f"kp = {_short(c.kp)}, kd = {_short(c.kd)}"
            if isinstance(c, PDGravity)
            else f"k1 = {_short(c.k1)}, K2 = {_short(c.K2)}"  # type: ignore[attr-defined]
        )
        parts = [f"{c.name}: b = {_short(c.barrier.b)}", gains]
        if isinstance(c, StateFeedback):
            parts.append(f"Gamma = {_short(c.gamma)}, sigma = {_short(c.sigma)}")
        if isinstance(c, OutputFeedback):
            parts.append(f"observer eps = {c.observer.eps:g}")
        dz = self.deadzone
        dz_fields = ", ".join(f"{f.name} = {_short(getattr(dz, f.name))}" for f in dataclasses.fields(dz))
        parts.append(f"{type(dz).__name__}({dz_fields})")
        parts.append(f"disturbance amplitude {_short(self.disturbance.amplitude)}")
        ref = self.reference
        if isinstance(ref, Sinusoid):
            parts.append(
                f"reference offset {_short(ref.offset)} + {_short(ref.amplitude)} sin({_short(ref.frequency)} t)"
            )
        else:
            parts.append(f"reference {type(ref).__name__}")
        return "; ".join(parts)

    # ---------------------------------------------------------------- build
    def load_robot(self) -> RobotModel:
        """The robot, with its locked joints."""
        return load_robot(self.robot, locked_joints=self.locked_joints)

    def build(self, robot: RobotModel | None = None) -> tuple[Plant, Controller, Reference]:
        """(plant, controller, reference), validated against the robot's joint count."""
        robot = robot or self.load_robot()
        plant = Plant(
            robot,
            deadzone=self.deadzone,
            disturbance=self.disturbance,
            damping=self.damping,
            saturation=self.saturation,
        )
        from .simulate import validate_run

        validate_run(
            plant,
            self.controller,
            self.reference,
            duration=self.duration,
            dt=self.dt,
            q0=self.q0,
            dq0=self.dq0,
            record_every=self.record_every,
            integrator=self.integrator,
        )
        return plant, self.controller, self.reference

    def run(self, *, progress: Any = None, robot: RobotModel | None = None) -> Any:
        """Simulate; returns the :class:`~nlinkbln.result.SimulationResult`."""
        from .simulate import simulate

        plant, ctrl, ref = self.build(robot)
        return simulate(
            plant,
            ctrl,
            ref,
            duration=self.duration,
            integrator=self.integrator,
            dt=self.dt,
            rtol=self.rtol,
            atol=self.atol,
            q0=self.q0,
            dq0=self.dq0,
            record_every=self.record_every,
            progress=progress,
            metadata={"experiment": self.to_plain(), "label": ctrl.name, "settings": self.describe()},
        )

    # ------------------------------------------------------------ overrides
    def with_controller_kind(self, kind: str) -> Experiment:
        """Another controller type, keeping the gains and barrier where both have them."""
        if kind not in CONTROLLERS:
            raise ConfigurationError(f"unknown controller {kind!r}; expected one of {', '.join(CONTROLLERS)}")
        cls = CONTROLLERS[kind]
        if type(self.controller) is cls:  # not isinstance: OutputFeedback is a StateFeedback
            return self
        old = self.controller
        if cls is PDGravity:
            new: Controller = PDGravity(barrier=Quadratic(old.barrier.b))
        else:
            # PD's barrier only reports; the BLF controllers start constrained
            kw = {"barrier": old.barrier.as_kind(True) if isinstance(old, PDGravity) else old.barrier}
            if not isinstance(old, PDGravity):
                kw.update(k1=old.k1, K2=old.K2)  # type: ignore[attr-defined]
            if issubclass(cls, StateFeedback) and isinstance(old, StateFeedback):
                kw.update({f.name: getattr(old, f.name) for f in dataclasses.fields(StateFeedback) if f.name not in kw})
            new = cls(**kw)
        return dataclasses.replace(self, controller=new)

    def with_gains(self, *, k1: Any = None, k2: Any = None) -> Experiment:
        """Override k1 and/or K2 (for PD: kp and kd)."""
        c = self.controller
        if isinstance(c, PDGravity):
            c = dataclasses.replace(
                c, **({"kp": k1} if k1 is not None else {}), **({"kd": k2} if k2 is not None else {})
            )
        else:
            c = dataclasses.replace(  # type: ignore[type-var]
                c, **({"k1": k1} if k1 is not None else {}), **({"K2": k2} if k2 is not None else {})
            )
        return dataclasses.replace(self, controller=c)

    def with_bound(self, b: Any = None, *, constrained: bool | None = None) -> Experiment:
        """Override the bound and/or switch between log barrier and quadratic."""
        c = self.controller
        bb = c.barrier.b if b is None else b
        want = c.constrained if constrained is None else constrained
        if isinstance(c, PDGravity):
            want = False
        return dataclasses.replace(self, controller=c.with_barrier(c.barrier.as_kind(want, bb)))

    # --------------------------------------------------------------- TOML
    def to_plain(self) -> dict[str, Any]:
        """A plain dict (None entries left out, as TOML has no null)."""
        out: dict[str, Any] = {}
        for name in _TOP_KEYS:
            v = getattr(self, name)
            if v is None or (name == "notes" and not v):
                continue
            out[name] = to_plain(v)
        if isinstance(out.get("locked_joints"), (list, tuple)):
            out["locked_joints"] = list(out["locked_joints"])
        return out

    def to_toml(self) -> str:
        """The full configuration as TOML (what ``--print-config`` prints)."""
        import tomli_w

        return tomli_w.dumps(_tomlable(self.to_plain()))

    @classmethod
    def from_plain(cls, d: dict[str, Any], *, where: str = "config") -> Experiment:
        """Build from a plain dict; unknown keys and wrong types are errors naming the key."""
        if not isinstance(d, dict):
            raise ConfigurationError(f"{where}: expected a table, got {type(d).__name__}")
        unknown = sorted(set(d) - set(_TOP_KEYS))
        if unknown:
            raise ConfigurationError(f"{where}: unknown key {unknown[0]!r}; the keys are {', '.join(_TOP_KEYS)}")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            if k in ("controller", "deadzone", "disturbance", "reference"):
                if not isinstance(v, dict) or "type" not in v:
                    raise ConfigurationError(f"{where}.{k}: expected a table with a 'type' key, got {v!r}")
            kw[k] = from_plain(v, where=f"{where}.{k}") if isinstance(v, dict) else v
        for k in ("duration", "dt", "rtol", "atol"):
            if k in kw and (isinstance(kw[k], bool) or not isinstance(kw[k], (int, float))):
                raise ConfigurationError(f"{where}.{k}: expected a number, got {kw[k]!r}")
        if "integrator" in kw and kw["integrator"] not in INTEGRATORS:
            raise ConfigurationError(
                f"{where}.integrator: expected one of {', '.join(INTEGRATORS)}, got {kw['integrator']!r}"
            )
        if "robot" in kw and not isinstance(kw["robot"], str):
            raise ConfigurationError(f"{where}.robot: expected a string, got {kw['robot']!r}")
        if "record_every" in kw and not isinstance(kw["record_every"], int):
            raise ConfigurationError(f"{where}.record_every: expected an integer, got {kw['record_every']!r}")
        if "locked_joints" in kw and isinstance(kw["locked_joints"], list):
            kw["locked_joints"] = tuple(kw["locked_joints"])
        return cls(**kw)

    @classmethod
    def from_result(cls, result: Any) -> Experiment:
        """The experiment that produced a :class:`~nlinkbln.result.SimulationResult` (to re-run it).

        Raises:
            ConfigurationError: The result came from a Python callable reference, which a
                file cannot hold.
        """
        cfg = result.config
        if "experiment" in cfg:
            return cls.from_plain(cfg["experiment"], where="result.config.experiment")
        ref = cfg.get("reference", {})
        if ref.get("type") == "FunctionReference":
            raise ConfigurationError("the result's reference was a Python function; it cannot be rebuilt from the file")
        plant = cfg["plant"]
        return cls(
            robot=plant["robot"],
            locked_joints=plant.get("locked_joints") or {},
            controller=from_plain(cfg["controller"], where="result.config.controller"),
            deadzone=from_plain(plant["deadzone"], where="result.config.plant.deadzone"),
            disturbance=from_plain(plant["disturbance"], where="result.config.plant.disturbance"),
            damping=plant.get("damping", True),
            saturation=plant.get("saturation", False),
            reference=from_plain(ref, where="result.config.reference"),
            duration=cfg["duration"],
            integrator=cfg.get("integrator", "rk4"),
            dt=cfg["dt"],
            **{k: cfg[k] for k in ("rtol", "atol") if k in cfg},
            q0=cfg.get("q0"),
            dq0=cfg.get("dq0"),
            record_every=cfg.get("record_every"),
        )

    @classmethod
    def from_toml(cls, text: str, *, where: str = "config") -> Experiment:
        """Parse TOML text (see :meth:`to_toml`)."""
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigurationError(f"{where}: not valid TOML ({exc})") from None
        return cls.from_plain(d, where=where)


def _short(v: Any) -> str:
    """A number, or a list of numbers, in 4 significant digits; equal entries shown once."""
    a = np.asarray(v, dtype=float)
    if a.ndim and a.size and np.all(a == a.flat[0]) and (a.ndim == 1 or a.shape[0] != a.shape[-1]):
        a = a.flat[0]
    if a.ndim == 2 and np.all(a == np.diag(np.diag(a))):
        a = np.diag(a)
        if np.all(a == a[0]):
            a = a[0]
    if a.ndim == 0:
        return f"{float(a):.4g}"
    return "[" + ", ".join(f"{x:.4g}" for x in a.ravel()) + "]"


def _tomlable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _tomlable(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [_tomlable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def _paper_controller(kind: str) -> Controller:
    from .paper import paper_controller

    if kind == "pd":
        return PDGravity(kp=400.0, kd=40.0, barrier=Quadratic(0.005))
    return paper_controller(kind)


def generic_defaults(robot: RobotModel, *, controller: str = "state-feedback") -> Experiment:
    """Defaults for a robot other than the paper arm.

    * Reference: per-joint sinusoids of amplitude min(0.1, 10 % of the joint range) [rad or m]
      at 0.5 rad/s around a nominal pose (0 where 0 is inside the limits, else mid-range),
      phases staggered so the joints do not move in lockstep; q(0) on the reference.
    * Bound: b = 0.05 on every joint (rad or m). The paper's 0.005 with its gain-free barrier
      is a stiffness 1/b^2 = 4e4 N m/rad, which a light wrist joint (inertia ~1e-3 kg m^2)
      cannot be integrated at with dt = 1e-4; 0.05 gives 400 N m/rad.
    * Gains: k1 = 5, K2 = 5 I as in the paper (above the proof's conditions (40), (77)).
    * Networks: the paper's per-joint 16-node grids at the corners of [-s, s]^4, where s is
      each input's range over the joints (|nominal| + A for q, A w + b for q' and alpha,
      the torque that holds the nominal pose for tau); inputs are divided by s and eta = 4.
      Gamma = 5000 and sigma = 0.002: the robot starts with W = 0 and must not fall through
      the bound while the networks learn its gravity (with the paper's Gamma = 100 and
      sigma = 0.02, UR5's shoulder reaches |e1| = 0.049 of b = 0.05 and keeps an RMS error
      of 0.016 rad; with these, 0.0019 and 0.0014).
    * Plant: a linear deadzone with breakpoints at +-2 % of each joint's effort limit (or
      +-0.5 N m without limits), the paper's disturbance scaled to 2 % of the effort
      limit, and the URDF damping.
    """
    if controller not in CONTROLLERS:
        raise ConfigurationError(f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}")
    n = robot.n
    lo, hi = robot.lower_limits, robot.upper_limits
    finite = np.isfinite(lo) & np.isfinite(hi)
    rng = np.where(finite, hi - lo, 2 * np.pi)
    mid = np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)
    nominal = np.where(~finite | ((lo <= 0) & (hi >= 0)), 0.0, mid)
    nominal = np.where(finite, np.clip(nominal, lo + 0.2 * rng, hi - 0.2 * rng), nominal)
    amp = np.minimum(0.1, 0.1 * rng)
    omega = 0.5
    phase = np.linspace(0.0, np.pi, n, endpoint=False)
    ref = Sinusoid(amplitude=amp.tolist(), frequency=omega, phase=phase.tolist(), offset=nominal.tolist())
    effort = np.where(np.isfinite(robot.effort_limits) & (robot.effort_limits > 0), robot.effort_limits, 25.0)
    q_mid = ref(0.0, n)[0]
    hold = np.abs(robot.gravity(q_mid)) + 0.05 * effort
    b = 0.05
    # per-joint networks share their centres across joints, so each input's range s is the
    # largest over the joints; centres at the 2^4 corners of [-s, s], inputs divided by s
    s_q = max(float(np.max(np.abs(nominal) + amp)), b)
    s_v = float(np.max(amp * omega)) + b
    s_x = np.array([s_q, s_v, s_v, float(np.max(amp * omega**2)) + 5 * b])
    s_tau = np.array([float(hold.max()), s_q, s_v, s_v])
    network = RBFNetwork.grid(4, 2, -s_x, s_x, eta=4.0, scale=s_x.tolist())
    dz_network = RBFNetwork.grid(4, 2, -s_tau, s_tau, eta=4.0, scale=s_tau.tolist())
    barrier = LogBarrier(b)
    if controller == "model-based":
        ctrl: Controller = ModelBased(k1=5.0, K2=5.0, barrier=barrier)
    elif controller == "pd":
        ctrl = PDGravity(kp=(400.0 * np.ones(n)).tolist(), kd=40.0, barrier=Quadratic(b))
    else:
        cls = OutputFeedback if controller == "output-feedback" else StateFeedback
        ctrl = cls(
            k1=5.0,
            K2=5.0,
            barrier=barrier,
            network=network,
            deadzone_network=dz_network,
            gamma=5000.0,
            gamma_tau=5000.0,
            sigma=0.002,
            sigma_tau=0.002,
        )
    br = np.maximum(0.02 * effort, 0.5)
    dz = LinearDeadzone(b_r=br.tolist(), b_l=(-br).tolist(), m_r=1.0, m_l=1.0)
    dist = Disturbance(amplitude=(0.02 * effort).tolist())
    notes = f"{robot.source}: generic defaults (nlinkbln.experiment.generic_defaults)"
    return Experiment(
        robot=robot.source,
        locked_joints=dict(robot.locked_joints),
        controller=ctrl,
        deadzone=dz,
        disturbance=dist,
        reference=ref,
        notes=notes,
    )
