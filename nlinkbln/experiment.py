"""An experiment: every setting of one run in one object, with defaults per robot and TOML.

``Experiment.for_robot(spec)`` gives the paper's Section IV settings for ``paper-2dof`` and
generic defaults for any other robot (see :func:`generic_defaults`); ``to_toml`` /
``from_toml`` write and read the whole configuration, so a run can be repeated exactly.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._checks import check_seed, positive_scalar
from ._serial import from_plain, to_plain
from .barriers import LogBarrier, Quadratic
from .controllers import ModelBased, OutputFeedback, PDGravity, StateFeedback, resolve_controller
from .controllers.base import Controller, controller_name
from .deadzone import Deadzone, LinearDeadzone, NoDeadzone, NonlinearDeadzone
from .disturbance import Disturbance
from .exceptions import ConfigurationError
from .observer import HighGainObserver
from .plant import Plant
from .rbf import RBFNetwork
from .robot import RobotModel, load_robot
from .simulate import DEFAULT_ATOL, DEFAULT_RTOL, INTEGRATORS, MAX_STEPS, MIN_STEP
from .trajectory import Reference, Sinusoid

__all__ = ["DesignWarning", "Experiment", "generic_defaults"]

_TOP_KEYS = (
    "robot",
    "locked_joints",
    "duration",
    "integrator",
    "dt",
    "rtol",
    "atol",
    "min_step",
    "max_steps",
    "stop_on_violation",
    "q0",
    "dq0",
    "record_every",
    "controller",
    "deadzone",
    "disturbance",
    "damping",
    "saturation",
    "model_error",
    "model_error_seed",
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
        deadzone, disturbance, damping, saturation, model_error, model_error_seed: The plant
            (see :class:`~nlinkbln.plant.Plant`).
        reference: The desired trajectory.
        duration: Simulated time [s].
        integrator: ``"adaptive"`` (error-controlled Dormand-Prince 5(4), the default) or
            ``"rk4"`` (fixed step dt); see :func:`~nlinkbln.simulate.simulate`.
        dt: RK4's step, or the adaptive integrator's first step [s].
        rtol, atol: The adaptive integrator's tolerances.
        min_step, max_steps: The adaptive integrator's smallest step [s] and its budget of steps.
        stop_on_violation: As for :func:`~nlinkbln.simulate.simulate` (None: constrained
            controllers stop at the bound, unconstrained ones run on).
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
    model_error: float = 0.0
    model_error_seed: int = 0
    reference: Reference = field(default_factory=Sinusoid.paper)
    duration: float = 20.0
    integrator: str = "adaptive"
    dt: float = 1e-4
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    min_step: float = MIN_STEP
    max_steps: int = MAX_STEPS
    stop_on_violation: bool | None = None
    q0: Any = None
    dq0: Any = None
    record_every: int | None = None
    notes: str = ""

    def __post_init__(self) -> None:
        self.duration = positive_scalar("duration", self.duration)
        self.dt = positive_scalar("dt", self.dt)
        self.rtol = positive_scalar("rtol", self.rtol)
        self.atol = positive_scalar("atol", self.atol)
        self.min_step = positive_scalar("min_step", self.min_step)
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, (int, np.integer)) or self.max_steps < 1:
            raise ConfigurationError(f"max_steps must be a whole number >= 1, got {self.max_steps!r}")
        if self.stop_on_violation is not None and not isinstance(self.stop_on_violation, bool):
            raise ConfigurationError(f"stop_on_violation must be true or false, got {self.stop_on_violation!r}")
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
        lj = self.locked_joints
        ok = (isinstance(lj, (list, tuple)) and all(isinstance(j, str) for j in lj)) or (
            isinstance(lj, dict)
            and all(isinstance(k, str) and (v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v))) for k, v in lj.items())
        )  # fmt: skip
        if not ok:
            raise ConfigurationError(
                f"locked_joints must be a list of joint names or a table name = position, got {lj!r}"
            )
        check_seed("model_error_seed", self.model_error_seed)
        if self.record_every is not None and (
            isinstance(self.record_every, bool) or not isinstance(self.record_every, int) or self.record_every < 1
        ):
            raise ConfigurationError(f"record_every must be a whole number >= 1, got {self.record_every!r}")
        if not isinstance(self.robot, str) or not self.robot:
            raise ConfigurationError(f"robot must be a name or a URDF path, got {self.robot!r}")

    # ------------------------------------------------------------- defaults
    @classmethod
    def for_robot(
        cls,
        spec: str,
        *,
        locked_joints: Any = None,
        also_locked: Any = (),
        unlocked: Any = (),
        controller: str = "state-feedback",
    ) -> Experiment:
        """The paper's settings for ``paper-2dof``; :func:`generic_defaults` for any other robot.

        ``locked_joints``, ``also_locked`` and ``unlocked`` are as for
        :func:`~nlinkbln.robot.load_robot` (by default example-robot-data arms lock their
        gripper and finger joints).
        """
        name, kind_cls = resolve_controller(controller)
        if name not in BUILTIN_KINDS:  # a class of the user's: the robot's defaults, then its own design
            base = cls.for_robot(
                spec,
                locked_joints=locked_joints,
                also_locked=also_locked,
                unlocked=unlocked,
                controller="state-feedback",
            )
            return dataclasses.replace(base, controller=kind_cls.design_for(base))
        if spec == "paper-2dof" and not locked_joints and not also_locked:
            from .paper import INTEGRATOR

            ctrl = _paper_controller(controller)
            return cls(
                robot=spec,
                controller=ctrl,
                integrator=INTEGRATOR,
                notes="paper-2dof: the paper's Section IV settings, integrated as the reproduction is (RK4, dt = 1e-4)",
            )
        robot = load_robot(spec, locked_joints=locked_joints, also_locked=also_locked, unlocked=unlocked)
        return generic_defaults(robot, controller=controller)

    def describe(self) -> str:
        """One line naming the values this experiment runs with (gains, bound, plant, reference).

        Computed from the fields each time, so it matches a configuration edited in TOML.
        """
        c = self.controller
        if hasattr(c, "k1") and hasattr(c, "K2"):
            gains = f"k1 = {_short(c.k1)}, K2 = {_short(c.K2)}"  # type: ignore[attr-defined]
        elif hasattr(c, "kp") and hasattr(c, "kd"):
            gains = f"kp = {_short(c.kp)}, kd = {_short(c.kd)}"  # type: ignore[attr-defined]
        else:
            gains = type(c).__name__
        parts = [f"{c.name}: b = {_short(c.barrier.b)}", gains]
        if isinstance(c, StateFeedback):
            parts.append(f"Gamma = {_short(c.gamma)}, sigma = {_short(c.sigma)}")
        if isinstance(c, OutputFeedback):
            parts.append(f"observer eps = {c.observer.eps:g}")
        dz = self.deadzone
        dz_fields = ", ".join(f"{f.name} = {_short(getattr(dz, f.name))}" for f in dataclasses.fields(dz))  # type: ignore[arg-type]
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
            model_error=self.model_error,
            model_error_seed=self.model_error_seed,
        )
        from .simulate import validate_run

        controller = self.controller.for_run(plant, self.reference, self.duration)
        validate_run(
            plant,
            controller,
            self.reference,
            duration=self.duration,
            dt=self.dt,
            q0=self.q0,
            dq0=self.dq0,
            record_every=self.record_every,
            integrator=self.integrator,
        )
        return plant, controller, self.reference

    def with_velocity_limits(self) -> Experiment:
        """Keep every |q'_i| below its URDF velocity (``--velocity-limits``): the model-based law with
        a barrier on e2 (:class:`~nlinkbln.controllers.ModelBased`, ``velocity_limits``), sized at
        build time by the margin condition.

        Raises:
            ConfigurationError: Another controller (state and output feedback do not know M, which
                the barrier on e2 needs; see the README).
        """
        c = self.controller
        if not isinstance(c, ModelBased):
            raise ConfigurationError(
                f"--velocity-limits is implemented for model-based only (its barrier on e2 needs M(q)); "
                f"got {c.name}: use --controller model-based"
            )
        return dataclasses.replace(self, controller=dataclasses.replace(c, velocity_limits=True, velocity_bound=None))

    def with_joint_limits(self, within: Any = None) -> Experiment:
        """The joint ranges of the URDF as the constraint (:class:`~nlinkbln.barriers.JointLimitBarrier`):
        q stays strictly inside every limited joint's range; joints without limits keep the bound b.
        ``within`` (a number or one per joint): also keep |e1| within it, by a smooth minimum
        (``--intersect-bound``). The barrier weight is the current barrier's small-error action.

        Raises:
            ConfigurationError: For PD (its barrier only reports).
        """
        from .barriers import JointLimitBarrier

        c = self.controller
        if isinstance(c, PDGravity):
            raise ConfigurationError(
                "the pd controller has no barrier term; --bound joint-limits needs model-based, state-feedback, "
                "output-feedback or a law of yours"
            )
        b = c.barrier.b if within is None else within
        new = JointLimitBarrier(b=b, weight=c.barrier.log_weight(), intersect=within is not None)
        return dataclasses.replace(self, controller=c.with_barrier(new))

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
            min_step=self.min_step,
            max_steps=self.max_steps,
            stop_on_violation=self.stop_on_violation,
            q0=self.q0,
            dq0=self.dq0,
            record_every=self.record_every,
            progress=progress,
            metadata={"experiment": self.to_plain(), "label": ctrl.name, "settings": self.describe()},
        )

    # ------------------------------------------------------------ overrides
    def design(self, kind: str) -> Controller:
        """The controller the defaults give this experiment's robot (with its locked joints) for
        ``kind``: the paper's for ``paper-2dof`` with nothing locked, else :func:`generic_defaults`."""
        name, cls = resolve_controller(kind)
        if name not in BUILTIN_KINDS:
            return cls.design_for(self)
        if self.robot == "paper-2dof" and not self.locked_joints:
            return _paper_controller(name)
        return generic_defaults(self.load_robot(), controller=name).controller

    def with_controller_kind(self, kind: str) -> Experiment:
        """Another controller type: the design for ``kind`` on this robot (:meth:`design`), with
        this experiment's barrier kind kept (converted by its small-error action, unless this is
        PD, whose barrier only reports); the plant, reference, disturbance and integrator stay.
        """
        _, cls = resolve_controller(kind)
        if type(self.controller) is cls:  # not isinstance: OutputFeedback is a StateFeedback
            return self
        return dataclasses.replace(self, controller=self._keep_barrier_kind(self.design(kind)))

    def _keep_barrier_kind(self, new: Controller) -> Controller:
        """``new`` with this controller's barrier kind (not for PD, on either side)."""
        old = self.controller
        if isinstance(old, PDGravity) or isinstance(new, PDGravity) or type(old.barrier) is type(new.barrier):
            return new
        bar = new.barrier
        return new.with_barrier(type(old.barrier).from_log_weight(bar.b, bar.log_weight()))

    def with_robot(self, spec: str) -> tuple[Experiment, tuple[str, ...]]:
        """This experiment on another robot: ``(experiment, re-derived fields)``.

        Re-derived from the new robot's defaults (:meth:`for_robot`), because they depend on it:
        the locked joints, the controller's design for the same kind and
        barrier kind, the deadzone's breakpoints unless there is no deadzone, the disturbance's
        amplitude unless it is zero, and the per-joint rate or frequency of the wrong length,
        the reference, q0 and dq0. Everything else stays as this experiment has it: duration,
        integrator, steps and tolerances, damping, saturation, model error and its seed, the
        disturbance's noise and seed.
        """
        kind = _kind_name(self.controller)
        fresh = Experiment.for_robot(spec, controller=kind)
        done = ["robot", "locked_joints", "controller", "reference", "q0", "dq0"]
        dz = self.deadzone
        if not isinstance(dz, NoDeadzone):
            dz = fresh.deadzone
            done.append("deadzone")
        dist = self.disturbance
        n = fresh.load_robot().n
        changes: dict[str, Any] = {}
        if np.any(np.asarray(dist.amplitude, dtype=float) != 0):
            changes["amplitude"] = fresh.disturbance.amplitude
        for f in ("rate", "frequency"):
            v = np.asarray(getattr(dist, f), dtype=float)
            if v.ndim and v.size != n:
                changes[f] = getattr(fresh.disturbance, f)
        if changes:
            dist = dataclasses.replace(dist, **changes)
            done += [f"disturbance.{f}" for f in changes]
        out = dataclasses.replace(
            self,
            robot=fresh.robot,
            locked_joints=fresh.locked_joints,
            controller=self._keep_barrier_kind(fresh.controller),
            deadzone=dz,
            disturbance=dist,
            reference=fresh.reference,
            q0=fresh.q0,
            dq0=fresh.dq0,
            notes=fresh.notes,
        )
        return out, tuple(done)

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

    def with_barrier(self, name: str) -> Experiment:
        """The controller with another barrier (a name of :data:`~nlinkbln.barriers.BARRIERS`:
        ``"log"``, ``"quadratic"``, ...), keeping the bound b and the law's action on small errors
        (:meth:`~nlinkbln.barriers.Barrier.from_log_weight`; ``"quadratic"`` is ``--unconstrained``).

        Raises:
            ConfigurationError: An unknown name, or a barrier other than the quadratic for PD
                (whose barrier only reports the bound).
        """
        from .barriers import BARRIERS

        if name not in BARRIERS:
            raise ConfigurationError(f"unknown barrier {name!r}; choose one of {', '.join(sorted(BARRIERS))}")
        c = self.controller
        if isinstance(c, PDGravity) and name != "quadratic":
            raise ConfigurationError(
                f"the pd controller has no barrier term (its b only reports violations); --barrier {name} "
                "needs model-based, state-feedback or output-feedback"
            )
        new = BARRIERS[name].from_log_weight(c.barrier.b, c.barrier.log_weight())
        return dataclasses.replace(self, controller=c.with_barrier(new))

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
        for k in ("duration", "dt", "rtol", "atol", "min_step"):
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
            model_error=plant.get("model_error", 0.0),
            model_error_seed=plant.get("model_error_seed", 0),
            reference=from_plain(ref, where="result.config.reference"),
            duration=cfg["duration"],
            integrator=cfg.get("integrator", "rk4"),
            dt=cfg["dt"],
            **{k: cfg[k] for k in ("rtol", "atol", "min_step", "max_steps", "stop_on_violation") if k in cfg},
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


def _kind_name(controller: Controller) -> str:
    """The CLI name of a controller's class (``state-feedback``, ..., or ``module:Class``)."""
    return controller_name(type(controller))


#: The kinds the generic design (and the paper) knows; other classes design themselves (Controller.design_for).
BUILTIN_KINDS = ("model-based", "state-feedback", "output-feedback", "pd")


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
    if a.ndim == 2:
        return f"{a.shape[0]}x{a.shape[1]} matrix with diagonal [" + ", ".join(f"{x:.4g}" for x in np.diag(a)) + "]"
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
        # not in the paper: the baseline's stiffness is half the barrier's 1/b^2 = 4e4 at e1 = 0,
        # enough that the uncompensated deadzone keeps it inside 0.15 b (kp = 400 left 1.1 b)
        return PDGravity(kp=2e4, kd=400.0, barrier=Quadratic(0.005))
    return paper_controller(kind)


#: Closed-loop bandwidth of the generic design [rad/s]: its floor and its ceiling.
OMEGA_MIN, OMEGA_MAX = 10.0, 60.0
#: The generic bound b [rad or m] and the share of it the gravity load may use before the
#: networks have learned it.
GENERIC_BOUND, GRAVITY_SHARE = 0.05, 0.25


def generic_defaults(robot: RobotModel, *, controller: str = "state-feedback") -> Experiment:
    """Defaults for a robot other than the paper arm, derived from the robot's own numbers.

    The paper's law has unit weights: its barrier term e1/(b^2 - e1^2) is a spring of
    stiffness 1/b^2 whatever the joint moves, which is 6e4 rad/s on a 1e-5 kg m^2 wrist and
    next to nothing on a UR10 shoulder. The BLF proof holds for any positive gains, so the
    generic design gives every joint the same closed-loop bandwidth omega and the same
    barrier margin, by writing the gains in acceleration units times each joint's inertia
    m_i = M_ii(q_nom) at the nominal pose (a joint whose URDF damping d_i outweighs it at omega
    moves as a damper: m_i = d_i / omega), and the damping gain times the whole M:

    * Reference: per-joint sinusoids of amplitude A_i = min(0.1, 10 % of the range) [rad or
      m] at 0.5 rad/s around a nominal pose (0 inside the limits, else mid-range, kept 20 %
      inside; where gravity there takes over half of a joint's effort limit, the seeded pose
      of 256 in the middle of the ranges that needs the least), staggered phases; q(0) and q'(0) on the reference (a start at rest would ask the
      heavy joints for K2 |q_d'(0)| at once).
    * Bandwidth: omega = sqrt(max_i g_i / (0.25 b)) clipped to [10, 60] rad/s, where
      g_i = |G_i(q_nom)| / m_i is joint i's gravity acceleration: before the networks learn
      the gravity load, the feedback holds it at |e1| <~ 0.25 b. One omega for all joints.
    * Bound b = 0.05 on every joint, weight kappa_i = m_i omega^2 b^2 (a spring m_i omega^2
      near e1 = 0 that still grows without bound at |e1| = b).
    * k1 = omega [1/s]; K2 = 2 omega M (a full matrix: the e2 loop M e2' = -K2 e2 decays at
      2 omega in every mode, so light joints are not shaken by heavy parents); the -e2 term's
      weight c_i = theta m_i omega, theta = min(0.25, mu / 2) with mu = lambda_min(D^-1/2 M D^-1/2),
      D = diag(m), so that K2 - 3 C > 0 (the proof's conditions (40) and (77)). Model-based:
      the same k1, K2, kappa. PD + gravity (no model of the deadzone, so it needs the stiffness):
      kp_i = 4 m_i omega^2 and kd = 4 omega M, critically damped at 2 omega; a diagonal kp keeps a
      proximal joint's deadzone error off the light distal joints (omega^2 M spread it: 1.2 b
      on a 50 g wrist), a full kd damps the coupled modes (a diagonal kd left 2 b on a 28-link
      chain).
    * With these, the fastest closed-loop mode is omega_f = omega sqrt(2 + lambda_max(M^-1 diag(m))):
      the diagonal terms on a coupled chain make it fast (3.3 omega for UR5, 8.4 for Panda,
      38 for a 28-link chain).
    * Networks: the paper's per-joint 16-node grids on the corners of [-1, 1]^4, eta = 4, each
      joint's signals divided by its own ranges s_i (``RBFNetwork.input_scale``): |nominal_i| + A_i
      for q, A_i w + b omega for q' and alpha, A_i w^2 + b omega^2 for alpha', its torque scale
      tau_i for tau (a light wrist's deadzone network then sees its own torque band, where a scale
      shared by the joints, the shoulder's, left its basis flat across it).
      Gamma_i = 0.4 tau_i / (omega b), where tau_i = max(|G_i|, m_i omega^2 b) is the joint's
      torque scale: the output W^T S moves by tau_i in about a second at e2 ~ omega b / 4.
      sigma_i = 0.01 / Gamma_i: the same leakage rate Gamma sigma = 0.01 1/s on every joint.
    * Output feedback: eps = 0.05 / omega_f (the observer's slow pole -0.27/eps at 5 omega_f),
      lambda_1 = 4, pi_2(0) from q_d'(0) (the controller knows the reference, not q'), and the
      velocity estimate saturated at V_i = A_i w + 4 omega b (Khalil's remedy against peaking:
      outside the set where the reference and the bound keep q' the estimate cannot drive the
      actuators).
    * Plant: the URDF effort limits saturate the received torque (Plant.saturation); a linear
      deadzone with breakpoints at +-5 % and the paper's disturbance at 2 % of tau_i, never more
      than the effort limit allows; the URDF damping.
    """
    if controller not in BUILTIN_KINDS:
        raise ConfigurationError(
            f"the generic design knows {', '.join(BUILTIN_KINDS)}, not {controller!r}; a class of yours designs "
            "itself (Controller.design_for)"
        )
    n = robot.n
    lo, hi = robot.lower_limits, robot.upper_limits
    finite = np.isfinite(lo) & np.isfinite(hi)
    rng = np.where(finite, hi - lo, 2 * np.pi)
    mid = np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)
    nominal = np.where(~finite | ((lo <= 0) & (hi >= 0)), 0.0, mid)
    nominal = np.where(finite, np.clip(nominal, lo + 0.2 * rng, hi - 0.2 * rng), nominal)
    nominal = _holdable_pose(robot, nominal, lo, hi, finite, rng)
    amp = np.minimum(0.1, 0.1 * rng)
    w_ref = 0.5
    phase = np.linspace(0.0, np.pi, n, endpoint=False)
    ref = Sinusoid(amplitude=amp.tolist(), frequency=w_ref, phase=phase.tolist(), offset=nominal.tolist())
    q_nom = ref(0.0, n)[0]
    M = robot.mass_matrix(q_nom)
    if np.any(np.diag(M) <= 0):
        i = int(np.argmin(np.diag(M)))
        raise ConfigurationError(
            f"{robot.source}: joint {robot.joint_names[i]!r} moves no mass (M_ii = {M[i, i]:g}); lock it (--lock)"
        )
    m = np.diag(M).copy()
    G = np.abs(robot.gravity(q_nom))
    b = GENERIC_BOUND
    g_acc = G / m
    omega = float(np.clip(np.sqrt(np.max(g_acc) / (GRAVITY_SHARE * b)), OMEGA_MIN, OMEGA_MAX))
    _warn_at_the_ceiling(robot, g_acc, omega, b)
    # a joint whose viscous damping outweighs its inertia at this bandwidth moves as a damper:
    # its effective inertia is d / omega (xarm7's wrist: M_77 = 1.4e-4 kg m^2, d = 2 N m s/rad)
    m = np.maximum(m, robot.damping / omega)
    tau_s = np.maximum(G, m * omega**2 * b)
    effort = np.where(np.isfinite(robot.effort_limits) & (robot.effort_limits > 0), robot.effort_limits, np.inf)
    k1 = omega
    # K2 = 2 omega M: the e2 loop M e2' = -K2 e2 is then -2 omega e2 in every mode, so a light
    # joint is not shaken by its heavy parents (a heavily damped joint adds its d / omega)
    Meff = 0.5 * (M + M.T) + np.diag(np.maximum(m - np.diag(M), 0.0))
    K2 = 2.0 * omega * Meff
    # the fastest closed-loop mode: omega sqrt(2 + lambda_max(M^-1 diag(m))) (K2 k1 and the barrier)
    w_fast = omega * float(np.sqrt(2.0 + np.linalg.eigvals(np.linalg.solve(Meff, np.diag(m))).real.max()))
    # c_i = theta m_i omega with theta <= mu / 2, mu = lambda_min(D^-1/2 M D^-1/2) (D = diag(m)):
    # then K2 - 3 C >= omega (2 mu - 3 theta) D > 0, the proof's conditions (40) and (77)
    d_half = 1.0 / np.sqrt(m)
    mu = float(np.linalg.eigvalsh(d_half[:, None] * Meff * d_half[None, :]).min())
    c = min(0.25, 0.5 * mu) * m * omega
    kappa = m * omega**2 * b**2
    barrier = LogBarrier(b, weight=_rounded(kappa))
    # each joint's network input ranges: its signals divided by them, the grid at the corners of [-1, 1]^4
    s_q = np.maximum(np.abs(nominal) + amp, b)
    s_v = amp * w_ref + b * omega
    s_a = amp * w_ref**2 + b * omega**2
    s_x = np.stack([s_q, s_v, s_v, s_a], axis=1)
    s_tau = np.stack([tau_s, s_q, s_v, s_v], axis=1)
    network = RBFNetwork.grid(4, 2, -1.0, 1.0, eta=4.0, input_scale=[_rounded(row) for row in s_x])
    dz_network = RBFNetwork.grid(4, 2, -1.0, 1.0, eta=4.0, input_scale=[_rounded(row) for row in s_tau])
    gamma = 0.4 * tau_s / (omega * b)
    sigma = 0.01 / gamma
    if controller == "model-based":
        ctrl: Controller = ModelBased(k1=k1, K2=_rounded_matrix(K2), barrier=barrier)
    elif controller == "pd":
        ctrl = PDGravity(kp=_rounded(4.0 * m * omega**2), kd=_rounded_matrix(2.0 * K2), barrier=Quadratic(b))
    else:
        kw: dict[str, Any] = dict(
            k1=k1,
            K2=_rounded_matrix(K2),
            barrier=barrier,
            network=network,
            deadzone_network=dz_network,
            gamma=_rounded(gamma),
            gamma_tau=_rounded(gamma),
            sigma=_rounded(sigma),
            sigma_tau=_rounded(sigma),
            e2_gain=_rounded(c),
        )
        if controller == "output-feedback":
            vmax = amp * w_ref + 4.0 * omega * b
            kw["observer"] = HighGainObserver(
                eps=float(f"{0.05 / w_fast:.3g}"),
                lam=(4.0,),
                velocity_bound=_rounded(vmax),
                dq0_estimate=_rounded(ref(0.0, n)[1]),  # the reference's, which the controller knows
            )
            ctrl = OutputFeedback(**kw)
        else:
            ctrl = StateFeedback(**kw)
    br = np.minimum(0.05 * tau_s, 0.05 * effort)
    dz = LinearDeadzone(b_r=_rounded(br), b_l=_rounded(-br), m_r=1.0, m_l=1.0)
    dist = Disturbance(amplitude=_rounded(np.minimum(0.02 * tau_s, 0.02 * effort)))
    notes = (
        f"{robot.source}: generic defaults (nlinkbln.experiment.generic_defaults): bandwidth omega = {omega:.3g} rad/s "
        f"on every joint, gains scaled by the effective inertias [{', '.join(f'{v:.3g}' for v in m)}]"
    )
    if robot.auto_locked:
        notes += f"; gripper/finger joints locked by default: {', '.join(robot.auto_locked)} (--unlock NAME keeps one)"
    unlimited = [j for j, e in zip(robot.joint_names, effort, strict=True) if not np.isfinite(e)]
    if unlimited:
        notes += f"; no effort limit in the URDF (0 or missing), so none is applied on: {', '.join(unlimited)}"
    return Experiment(
        robot=robot.source,
        locked_joints=dict(robot.locked_joints),
        controller=ctrl,
        deadzone=dz,
        disturbance=dist,
        reference=ref,
        dq0=_rounded(ref(0.0, n)[1]),
        notes=notes,
    )


def _warn_at_the_ceiling(robot: RobotModel, g_acc: np.ndarray, omega: float, b: float) -> None:
    """Warn, before any run, when the bandwidth ceiling leaves a joint's gravity load unheld.

    The design holds joint i's gravity acceleration g_i = |G_i| / m_i with a spring of m_i omega^2
    before the networks learn it: a static error of g_i / omega^2. Below the ceiling that is
    GRAVITY_SHARE b by construction; at the ceiling a joint whose g_i / omega^2 exceeds b
    (CEILING_SHARE) is held only by the barrier's steep wall, near the bound (a 20 g hand 0.6 m out
    on a 3 kg arm: 5.2 b by the spring, 0.70 b reached under state feedback).
    """
    share = g_acc / (omega**2 * b)
    i = int(np.argmax(share))
    if omega < OMEGA_MAX or share[i] <= CEILING_SHARE:
        return
    need = float(np.sqrt(g_acc[i] / (GRAVITY_SHARE * b)))
    warnings.warn(
        f"{robot.source}: joint {robot.joint_names[i]!r} carries a gravity load of {g_acc[i]:.3g} rad/s^2 per unit "
        f"inertia, which the generic design would hold at omega = {need:.3g} rad/s, but its bandwidth stops at "
        f"{OMEGA_MAX:g} rad/s: its spring alone leaves {share[i]:.2g} b, so expect |e1| near the bound on that joint; "
        f"lock it (--lock {robot.joint_names[i]}), or raise the bound to b >= {g_acc[i] / (CEILING_SHARE * omega**2):.3g} "
        "or the gains (k1, K2, barrier weight) of that joint",
        DesignWarning,
        stacklevel=3,
    )


class DesignWarning(UserWarning):
    """The generic design cannot give a robot its margin (see :func:`generic_defaults`)."""


#: At the bandwidth ceiling, the static gravity error g_i / omega^2 (in units of b) above which
#: the generic design warns.
CEILING_SHARE = 1.0

#: The share of its effort limit the gravity load at the nominal pose may take.
HOLD_SHARE = 0.5


def _holdable_pose(
    robot: RobotModel, nominal: np.ndarray, lo: np.ndarray, hi: np.ndarray, finite: np.ndarray, rng: np.ndarray
) -> np.ndarray:
    """The nominal pose, or, when gravity there takes more than half of some joint's effort
    limit, the pose among 256 seeded candidates in the middle 60 % of the ranges whose worst
    joint needs the smallest share of its limit (Baxter's shoulder needs 52.9 of 50 N m at 0)."""
    eff = np.where(np.isfinite(robot.effort_limits) & (robot.effort_limits > 0), robot.effort_limits, np.inf)

    def worst(q: np.ndarray) -> float:
        return float(np.max(np.abs(robot.gravity(q)) / eff))

    if worst(nominal) <= HOLD_SHARE:
        return nominal
    gen = np.random.default_rng(0)
    low = np.where(finite, lo + 0.2 * rng, -np.pi)
    high = np.where(finite, hi - 0.2 * rng, np.pi)
    candidates = [nominal] + [gen.uniform(low, high) for _ in range(256)]
    return min(candidates, key=worst)


def _rounded_matrix(a: np.ndarray) -> list[list[float]]:
    """A symmetric matrix in 6 significant digits, kept symmetric and positive definite."""
    r = [[float(f"{x:.6g}") for x in row] for row in 0.5 * (a + a.T)]
    return [[0.5 * (r[i][j] + r[j][i]) for j in range(len(r))] for i in range(len(r))]


def _rounded(v: Any) -> list[float]:
    """Per-joint values in 4 significant digits (readable TOML, and exactly what is run)."""
    return [float(f"{x:.4g}") for x in np.asarray(v, dtype=float)]
