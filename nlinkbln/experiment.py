"""An experiment: every setting of one run in one object, with defaults per robot and TOML.

``Experiment.for_robot(spec)`` gives the paper's Section IV settings for ``paper-2dof`` and
generic defaults for any other robot (see :func:`nlinkbln.design.generic_defaults`); ``to_toml`` /
``from_toml`` write and read the whole configuration, so a run can be repeated exactly.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _provenance as pv
from ._checks import check_seed, positive_scalar
from ._serial import from_plain, to_plain
from .controllers import ModelBased, OutputFeedback, PDGravity, StateFeedback, resolve_controller
from .controllers.base import Controller, controller_name
from .deadzone import Deadzone, NonlinearDeadzone
from .design import BUILTIN_KINDS, generic_defaults, paper_controller_for
from .design import _rounded as _rounded_start
from .disturbance import Disturbance
from .exceptions import ConfigurationError, NlinkblnError, RobotModelError
from .plant import Plant
from .robot import RobotModel, load_robot
from .simulate import DEFAULT_ATOL, DEFAULT_RTOL, INTEGRATORS, MAX_STEPS, MIN_STEP
from .trajectory import Reference, Sinusoid

__all__ = ["Experiment"]


@dataclass
class Experiment:
    """Everything one run needs.

    Attributes:
        robot: Built-in name, example-robot-data name, or URDF path.
        locked_joints: Joints frozen (names, comma lists or glob patterns, or name -> position).
        chain: ``"TIP_LINK"`` or ``"BASE_LINK:TIP_LINK"`` (empty: none): only the joints on that
            path stay free, every other one is locked (see :func:`~nlinkbln.robot.chain_joints`).
        package_dirs: Folders searched first for a URDF's ``package://`` packages (``--package-dir``;
            see :func:`~nlinkbln.urdf.find_package`), from which a recording may embed files.
        xacro_args: ``NAME:=VALUE`` arguments of a xacro robot file (``--xacro-arg``).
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
        given: The dotted paths of the settings the user gave (``"duration"``,
            ``"controller.barrier.intersect"``; a path ending in ``type`` gives a record's class,
            whose other fields stay derived). Every other setting is the robot's design
            (:meth:`for_robot`), and a re-derivation (:meth:`with_robot`,
            :meth:`with_controller_kind`, :meth:`with_reference`, a sweep axis) recomputes it.
            A value that differs from the design counts as given whether it is listed or not
            (:meth:`given_paths`); list one to keep it even where it equals the design.

    A replaced reference moves a derived start with it: ``dataclasses.replace(exp, reference=r)``
    starts on ``r`` (dq0 = r's q_d'(0) when the design starts on its reference) unless ``dq0`` is
    given.
    """

    robot: str = "paper-2dof"
    locked_joints: Any = ()
    chain: str = ""
    package_dirs: tuple[str, ...] = ()
    xacro_args: tuple[str, ...] = ()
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
    given: tuple[str, ...] = field(default=(), compare=False)
    _start_ref: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.duration = positive_scalar("duration", self.duration)
        self.dt = positive_scalar("dt", self.dt)
        self.rtol = positive_scalar("rtol", self.rtol)
        self.atol = positive_scalar("atol", self.atol)
        self.min_step = positive_scalar("min_step", self.min_step)
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, (int, np.integer)) or self.max_steps < 1:
            raise ConfigurationError(f"max_steps must be a whole number >= 1, got {self.max_steps!r}")
        if self.stop_on_violation is not None and not isinstance(self.stop_on_violation, bool):
            raise ConfigurationError(f"stop_on_violation: expected true or false, got {self.stop_on_violation!r}")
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
        if not isinstance(self.chain, str):
            raise ConfigurationError(f"chain must be a string TIP_LINK or BASE_LINK:TIP_LINK, got {self.chain!r}")
        self.package_dirs = _strings(self.package_dirs, "package_dirs", "folders")
        self.xacro_args = _strings(self.xacro_args, "xacro_args", "NAME:=VALUE arguments")
        check_seed("model_error_seed", self.model_error_seed)
        if self.record_every is not None and (
            isinstance(self.record_every, bool) or not isinstance(self.record_every, int) or self.record_every < 1
        ):
            raise ConfigurationError(f"record_every must be a whole number >= 1, got {self.record_every!r}")
        if not isinstance(self.robot, str) or not self.robot:
            raise ConfigurationError(f"robot must be a name or a URDF path, got {self.robot!r}")
        _check_booleans(self)
        self.given = _given_tuple(self.given)
        self.reference = self.reference.for_experiment(self)  # a task-space path: bound to this robot
        old = self._start_ref
        if old is not None and old is not self.reference and not pv.same(old, self.reference):
            self._move_start(old)
        self._start_ref = self.reference

    def _move_start(self, old: Reference) -> None:
        """A derived start (dq0, an observer's dq0_estimate) on the old reference moves to the new one."""
        given = set(self.given)
        if "dq0" not in given and self.dq0 is not None:
            moved = _start_on(old, self.reference, self.dq0)
            if moved is not None:
                self.dq0 = moved
        obs = getattr(self.controller, "observer", None)
        est = getattr(obs, "dq0_estimate", None)
        if est is not None and "controller.observer.dq0_estimate" not in given:
            moved = _start_on(old, self.reference, est)
            if moved is not None:
                obs = dataclasses.replace(obs, dq0_estimate=moved)
                self.controller = dataclasses.replace(self.controller, observer=obs)  # type: ignore[type-var]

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
        chain: str = "",
        package_dirs: Any = (),
        xacro_args: Any = (),
    ) -> Experiment:
        """The paper's settings for ``paper-2dof``; :func:`generic_defaults` for any other robot.

        ``locked_joints``, ``also_locked``, ``unlocked``, ``chain``, ``package_dirs`` and
        ``xacro_args`` are as for :func:`~nlinkbln.robot.load_robot` (by default example-robot-data
        arms lock their gripper and finger joints).
        """
        files = (_strings(package_dirs, "package_dirs", "folders"), _strings(xacro_args, "xacro_args", "arguments"))
        name, kind_cls = resolve_controller(controller)
        if name not in BUILTIN_KINDS:  # a class of the user's: the robot's defaults, then its own design
            base = cls.for_robot(
                spec,
                locked_joints=locked_joints,
                also_locked=also_locked,
                unlocked=unlocked,
                controller="state-feedback",
                chain=chain,
                package_dirs=files[0],
                xacro_args=files[1],
            )
            return dataclasses.replace(base, controller=kind_cls.design_for(base))
        exp = cls._for_robot(spec, name, locked_joints, also_locked, unlocked, chain, files)
        if not also_locked and not unlocked:
            locks = dict(exp.locked_joints) if isinstance(exp.locked_joints, dict) else exp.locked_joints
            _DESIGNS[_design_key(spec, locked_joints, name, chain, files)] = dataclasses.replace(
                exp, given=(), locked_joints=locks
            )
        return exp

    @classmethod
    def _for_robot(
        cls,
        spec: str,
        controller: str,
        locked_joints: Any,
        also_locked: Any,
        unlocked: Any,
        chain: str = "",
        files: tuple[tuple[str, ...], tuple[str, ...]] = ((), ()),
    ) -> Experiment:
        """:meth:`for_robot` for a built-in kind (a chain, package folders and xacro arguments are
        given settings of the robot; ``files``: the latter two)."""
        locks_given = locked_joints is not None or bool(also_locked) or bool(unlocked)
        given = ("locked_joints",) * locks_given + ("chain",) * bool(chain)
        given += ("package_dirs",) * bool(files[0]) + ("xacro_args",) * bool(files[1])
        robot_files = {"package_dirs": files[0], "xacro_args": files[1]}
        if spec == "paper-2dof" and not locked_joints and not also_locked and not chain:
            from .paper import INTEGRATOR

            ctrl = paper_controller_for(controller)
            return cls(
                robot=spec,
                controller=ctrl,
                integrator=INTEGRATOR,
                given=given,
                **robot_files,
                notes="paper-2dof: the paper's Section IV settings, integrated with RK4 at dt = 1e-4 (the reproduction "
                "runs its cases at 2.5e-4, within 0.4 % of b of these; the stiff PD baseline needs 1e-4)",
            )
        robot = load_robot(
            spec, locked_joints=locked_joints, also_locked=also_locked, unlocked=unlocked, chain=chain, **robot_files
        )
        designed = generic_defaults(robot, controller=controller).settings()
        return cls(**{**designed, "chain": chain, **robot_files}, given=given)

    def describe(self) -> str:
        """One line naming the values this experiment runs with (gains, bound, plant, reference).

        Computed from the fields each time, so it matches a configuration edited in TOML.
        """
        rows = dict(self.describe_rows())
        parts = [f"{rows.pop('controller')}: b = {rows.pop('bound b')}"]
        parts += [f"{k} {v}" if k in ("observer", "disturbance", "reference") else v for k, v in rows.items()]
        return "; ".join(parts)

    def describe_rows(self) -> list[tuple[str, str]]:
        """What :meth:`describe` says, as (setting, value) pairs: the controller, the bound b, the
        gains, the adaptation or the observer, the deadzone, the disturbance and the reference."""
        c = self.controller
        gains = ", ".join(f"{g} = {_short(getattr(c, g))}" for g in c.gains if hasattr(c, g)) or type(c).__name__
        rows = [("controller", c.name), ("bound b", _short(c.barrier.b)), ("gains", gains)]
        if isinstance(c, StateFeedback):
            rows.append(("adaptation", f"Gamma = {_short(c.gamma)}, sigma = {_short(c.sigma)}"))
        if isinstance(c, OutputFeedback):
            rows.append(("observer", f"eps = {c.observer.eps:g}"))
        dz = self.deadzone
        dz_fields = ", ".join(f"{f.name} = {_short(getattr(dz, f.name))}" for f in dataclasses.fields(dz))  # type: ignore[arg-type]
        rows.append(("deadzone", f"{type(dz).__name__}({dz_fields})"))
        rows.append(("disturbance", f"amplitude {_short(self.disturbance.amplitude)}"))
        ref = self.reference
        if isinstance(ref, Sinusoid):
            rows.append(
                ("reference", f"offset {_short(ref.offset)} + {_short(ref.amplitude)} sin({_short(ref.frequency)} t)")
            )
        else:
            rows.append(("reference", type(ref).__name__))
        return rows

    def __repr__(self) -> str:
        """One line (robot, controller, duration, integrator), not every record's fields."""
        from ._display import experiment_repr

        return experiment_repr(self)

    def _repr_html_(self) -> str:
        """A notebook's view: the robot, the run's length and what :meth:`describe` says, as a table."""
        from ._display import experiment_html

        return experiment_html(self)

    # ---------------------------------------------------------------- build
    def load_robot(self) -> RobotModel:
        """The robot, with its locked joints (its chain, package folders and xacro arguments)."""
        return load_robot(
            self.robot,
            locked_joints=self.locked_joints,
            chain=self.chain or None,
            package_dirs=self.package_dirs,
            xacro_args=self.xacro_args,
        )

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
        from .simulate import _for_start, validate_run

        controller = self.controller.for_run(plant, self.reference, self.duration)
        controller = _for_start(controller, robot, self.reference, self.q0)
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

    # ------------------------------------------------------------ provenance
    def design(self, kind: str) -> Controller:
        """The controller the defaults give this experiment's robot (with its locked joints) for
        ``kind``: the paper's for ``paper-2dof`` with nothing locked, else :func:`generic_defaults`."""
        name, cls = resolve_controller(kind)
        if name not in BUILTIN_KINDS:
            return cls.design_for(self)
        if self.robot == "paper-2dof" and not self.locked_joints and not self.chain:
            return paper_controller_for(name)
        return generic_defaults(self.load_robot(), controller=name).controller

    def derived(self) -> Experiment:
        """The robot's design for this experiment's robot, locks and controller kind, without any
        given setting (what :meth:`for_robot` gives)."""
        locks = self.locked_joints if self._locks_given() else None
        return _design(self.robot, locks, _kind_name(self.controller), self.chain, self._files())

    def _files(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(package folders, xacro arguments): the settings besides the chain that choose the robot's files."""
        return self.package_dirs, self.xacro_args

    def given_paths(self) -> tuple[str, ...]:
        """The dotted paths of every setting the user gave: those listed in :attr:`given`, and every
        one whose value differs from :meth:`derived` (with the listed ones applied)."""
        return tuple(sorted(pv.dotted(p) for p in self._pins()))

    def _locks_given(self) -> bool:
        if "locked_joints" in self.given:
            return True
        design = _design(self.robot, None, _kind_name(self.controller), self.chain, self._files())
        return not _same_locks(self.locked_joints, design.locked_joints)

    def _pins(self) -> set[pv.Path]:
        pins = {pv.split(p) for p in self.given}
        if self._locks_given():
            pins.add(("locked_joints",))
        found = pv.differences(self, self.derived(), pins, _convert)
        return {p for p in found if p != ("controller", "type")}

    def _rederive(
        self, source: Experiment, pins: set[pv.Path], *, robot: str | None = None, kind: str | None = None
    ) -> Experiment:
        """The design for ``robot`` (default: the source's), the source's locks when given, the
        source's chain (a robot without its links refuses it in one line) and ``kind`` (default:
        the source's), with the value of every path in ``pins`` from ``source``."""
        robot = source.robot if robot is None else robot
        kind = _kind_name(source.controller) if kind is None else kind
        locks = source.locked_joints if ("locked_joints",) in pins else None
        try:
            design = _design(robot, locks, kind, source.chain, source._files())
        except RobotModelError as exc:
            if not source.chain:
                raise
            raise ConfigurationError(f"chain {source.chain!r} on {robot}: {' '.join(str(exc).split())}") from None
        out = pv.replay(design, source, pins, _convert)
        return dataclasses.replace(out, given=tuple(sorted(pv.dotted(p) for p in pins)))

    def _with(self, source: Experiment, add: Any = (), replaced: Any = ()) -> Experiment:
        """``source`` (this experiment with a change) re-derived, with this experiment's given
        settings and the paths ``add`` given; a given path under a ``replaced`` record that the new
        record does not have is dropped (the user replaced the record)."""
        pins = self._pins()
        for node in replaced:
            pins = {p for p in pins if p[: len(node)] != node or _resolves(source, p)}
        return self._rederive(source, pins | {pv.split(p) if isinstance(p, str) else p for p in add})

    def with_robot(self, spec: str, *, chain: str | None = None) -> tuple[Experiment, tuple[str, ...]]:
        """This experiment on another robot: ``(experiment, re-derived fields)``.

        The robot's design (:meth:`for_robot`, same controller kind) with every given setting
        (:meth:`given_paths`) kept; a given setting the new robot's design cannot take is refused
        in one line (a per-joint value of another length when the experiment is built). The
        re-derived fields are the top-level ones whose value changed and that were not given.
        ``chain``: the new robot's chain (given), in place of this experiment's (which names links
        of this robot).
        """
        pins = self._pins()
        source = self
        if chain is not None:
            source, pins = dataclasses.replace(self, chain=chain), pins | {("chain",)}
        out = self._rederive(source, pins, robot=spec)
        whole = {p[0] for p in pins if len(p) == 1}
        changed = [k for k in ("locked_joints", "controller", *_REPLAYED) if k not in whole]
        fields = ["robot", *dict.fromkeys(k for k in changed if not pv.same(getattr(self, k), getattr(out, k)))]
        return out, tuple(fields)

    def with_controller_kind(self, kind: str) -> Experiment:
        """Another controller type: the design for ``kind`` on this robot (:meth:`design`) with every
        given setting kept (a barrier kind converted by its small-error action), or refused in one
        line where the new kind has no such setting (``velocity_limits`` on PD, ``inertia_bound`` on model-based)."""
        name, cls = resolve_controller(kind)
        if type(self.controller) is cls:  # not isinstance: OutputFeedback is a StateFeedback
            return self
        return self._rederive(self, self._pins(), kind=name)

    def with_reference(self, reference: Any) -> Experiment:
        """Another reference: a :class:`~nlinkbln.trajectory.Reference` (given whole), or a kind by
        name or ``module:Class`` (designed for the robot by its ``design_for``; this experiment's own
        when it is of that class). A derived start (dq0, the observer's estimate) moves with it."""
        from ._serial import resolve_kind
        from .trajectory import REFERENCES

        if isinstance(reference, Reference):
            new, add = reference, pv.leaves(reference, ("reference",))
        elif isinstance(reference, str):
            cls = resolve_kind(reference, REFERENCES, Reference, "reference")
            new = self.reference if type(self.reference) is cls else cls.design_for(self)
            if not isinstance(new, Reference):
                raise ConfigurationError(f"{cls.__name__}.design_for returned {new!r:.60}, not a Reference")
            add = [("reference", "type")]
        else:
            raise ConfigurationError(f"reference must be a Reference or a kind's name, got {reference!r:.60}")
        return self._with(dataclasses.replace(self, reference=new), add, replaced=[("reference",)])

    def with_deadzone(self, kind: Any) -> Experiment:
        """Another deadzone: a :class:`~nlinkbln.deadzone.Deadzone` (given whole), or a kind by name or
        ``module:Class`` (``--deadzone``; one of the class this experiment has keeps its breakpoints)."""
        from ._serial import resolve_kind
        from .deadzone import DEADZONES

        if isinstance(kind, Deadzone):
            return self._with(dataclasses.replace(self, deadzone=kind), pv.leaves(kind, ("deadzone",)), [("deadzone",)])
        cls = resolve_kind(kind, DEADZONES, Deadzone, "deadzone")
        new = self.deadzone if type(self.deadzone) is cls else _convert(self, ("deadzone",), self.deadzone, cls, {})
        return self._with(dataclasses.replace(self, deadzone=new), [("deadzone", "type")], [("deadzone",)])

    def with_settings(self, values: Mapping[str, Any]) -> Experiment:
        """Settings by dotted path (``{"duration": 2.0, "controller.barrier.b": 0.01}``), given: the
        way a sweep's axes and ``--config`` edits set them. A path ending in ``type`` names a record's
        class (``"Quadratic"``, ``module:Class``), converted as a re-derivation converts it.

        Raises:
            ConfigurationError: A path that does not exist, or a value its record refuses (one line).
        """
        source, add, leaves = self, [], {}
        for path in sorted(values, key=lambda p: (not p.endswith(".type"), p.count("."))):
            keys = pv.split(path)
            value = values[path]
            if keys[-1] == "type":
                node = _get(source, keys[:-1], path)
                source = _set(source, {keys[:-1]: _convert(source, keys[:-1], node, _record_class(value, path), {})})
                add += [keys]
            else:
                _get(source, keys, path)
                add += pv.leaves(value, keys)
                leaves[keys] = value
        source = _set(source, leaves) if leaves else source
        replaced = [p[:-1] for p in add if p[-1] == "type"]
        return self._with(source, add, replaced)

    def with_chain(self, chain: str) -> Experiment:
        """Another chain (``"TIP_LINK"``, ``"BASE_LINK:TIP_LINK"``, ``""``: none; given): the design
        for the robot with only that path free, every other given setting kept."""
        return self._with(dataclasses.replace(self, chain=chain), ["chain"])

    def with_locked_joints(self, locked: Any) -> Experiment:
        """Other locked joints (names, or name -> position; given): the design for the robot with
        them, every other given setting kept."""
        return self._with(dataclasses.replace(self, locked_joints=locked), ["locked_joints"])

    def with_lock_flags(self, lock: Sequence[str] = (), unlock: Sequence[str] = ()) -> Experiment:
        """This experiment's locks with ``lock`` added and ``unlock`` taken out (names, comma lists,
        glob patterns: ``--lock``/``--unlock`` on ``--config``; a table of positions keeps them;
        given), the design re-derived for them, every other given setting kept.

        Raises:
            RobotModelError: A name or pattern matches no moving joint (one line naming those that exist).
        """
        if not lock and not unlock:
            return self
        from .robot import edited_locks

        return self.with_locked_joints(edited_locks(self.load_robot(), self.locked_joints, lock, unlock))

    def with_gains(self, *, k1: Any = None, k2: Any = None) -> Experiment:
        """Override the controller's gains (``--k1``, ``--k2``): the fields its class declares as
        ``gains`` (k1 and K2; PD: kp and kd; a Law: its own); given.

        Raises:
            ConfigurationError: The controller declares no gain for a value given (one line).
        """
        c = self.controller
        names = type(c).gains
        values = {}
        for k, (flag, value) in enumerate((("--k1", k1), ("--k2", k2))):
            if value is None:
                continue
            if k >= len(names) or not any(f.name == names[k] for f in dataclasses.fields(c)):  # type: ignore[arg-type]
                raise ConfigurationError(
                    f"{flag}: {type(c).__name__} declares no field for it (its gains: {', '.join(names) or 'none'}); "
                    f"name the fields in the class, e.g. gains = ('kp', 'kd'), or set the field in the TOML"
                )
            values[f"controller.{names[k]}"] = value
        return self.with_settings(values) if values else self

    def with_barrier(self, name: str) -> Experiment:
        """The controller with another barrier (a name of :data:`~nlinkbln.barriers.BARRIERS`:
        ``"log"``, ``"quadratic"``, ..., or ``module:Class`` for one of yours), keeping the bound b
        and the law's action on small errors (:meth:`~nlinkbln.barriers.Barrier.from_log_weight`;
        ``"quadratic"`` is ``--unconstrained``; ``"joint-limits"`` is :meth:`with_joint_limits`).
        The barrier's type is given.

        Raises:
            ConfigurationError: An unknown name, or a barrier other than the quadratic for PD
                (whose barrier only reports the bound).
        """
        from ._serial import resolve_kind
        from .barriers import BARRIERS, Barrier

        cls = resolve_kind(name, BARRIERS, Barrier, "barrier")
        if cls is BARRIERS.get("joint-limits"):
            return self.with_joint_limits()
        c = self.controller
        if isinstance(c, PDGravity) and name != "quadratic":
            raise ConfigurationError(
                f"the pd controller has no barrier term (its b only reports violations); --barrier {name} "
                "needs model-based, state-feedback or output-feedback"
            )
        new = cls.from_log_weight(c.barrier.b, c.barrier.log_weight())
        path = ("controller", "barrier")
        return self._with(self._barrier_source(new), [(*path, "type")], [path])

    def with_bound(self, b: Any = None, *, constrained: bool | None = None) -> Experiment:
        """Override the bound and/or switch between log barrier and quadratic (given)."""
        c = self.controller
        bb = c.barrier.b if b is None else b
        want = c.constrained if constrained is None else constrained
        if isinstance(c, PDGravity):
            want = False
        new = c.barrier.as_kind(want, bb)
        path = ("controller", "barrier")
        add = ([(*path, "b")] if b is not None else []) + (
            [(*path, "type")] if type(new) is not type(c.barrier) else []
        )
        return self._with(self._barrier_source(new), add, [path])

    def with_velocity_limits(self) -> Experiment:
        """Keep every |q'_i| below its URDF velocity (``--velocity-limits``): the model-based law with
        a barrier on e2 (:class:`~nlinkbln.controllers.ModelBased`, ``velocity_limits``), or state and
        output feedback with a barrier on e2^T M e2 (:mod:`~nlinkbln.controllers.nn_velocity`), sized
        at build time by the margin condition. Given.

        Raises:
            ConfigurationError: Another controller (PD, a Law: no velocity barrier).
        """
        c = self.controller
        if not isinstance(c, (ModelBased, StateFeedback)):
            raise ConfigurationError(
                f"--velocity-limits is implemented for model-based, state-feedback and output-feedback (a barrier "
                f"on e2); got {c.name}: use one of those with --controller"
            )
        return self.with_settings({"controller.velocity_limits": True})

    def with_joint_limits(self, within: Any = None) -> Experiment:
        """The joint ranges of the URDF as the constraint (:class:`~nlinkbln.barriers.JointLimitBarrier`):
        q stays strictly inside every limited joint's range; joints without limits keep the bound b.
        ``within`` (a number or one per joint): also keep |e1| within it, by a smooth minimum
        (``--intersect-bound``). The law's small-error action is kept: the term's slope at e1 = 0,
        w / b^2 of the current barrier (its log weight w and bound b), is the new barrier's ``slope``
        (kappa_i = slope_i k_i^2 at the reference's start, :meth:`JointLimitBarrier.for_run`).
        The barrier's type, ``intersect`` and (with ``within``) b are given.

        Raises:
            ConfigurationError: For PD (its barrier only reports).
        """
        path = ("controller", "barrier")
        add = [(*path, "type"), (*path, "intersect")] + ([(*path, "b")] if within is not None else [])
        return self._with(self._barrier_source(self._joint_limit_barrier(within)), add, [path])

    def _joint_limit_barrier(self, within: Any = None) -> Any:
        """The joint-limit barrier :meth:`with_joint_limits` puts in place of the current barrier."""
        from .barriers import JointLimitBarrier

        c = self.controller
        if isinstance(c, PDGravity):
            raise ConfigurationError(
                "the pd controller has no barrier term; --bound joint-limits needs model-based, state-feedback, "
                "output-feedback or a law of yours"
            )
        old = c.barrier
        slope = JointLimitBarrier.from_log_weight(old.b, old.log_weight()).slope
        return JointLimitBarrier(b=old.b if within is None else within, slope=slope, intersect=within is not None)

    def _barrier_source(self, barrier: Any) -> Experiment:
        return dataclasses.replace(self, controller=self.controller.with_barrier(barrier))

    # --------------------------------------------------------------- TOML
    def to_plain(self) -> dict[str, Any]:
        """A plain dict (None entries left out, as TOML has no null), with ``given``: the paths of
        the settings the user gave (a given path whose value is missing is None)."""
        out: dict[str, Any] = {}
        for name in _TOP_KEYS:
            v = getattr(self, name)
            if v is None or (name in ("notes", "chain", "package_dirs", "xacro_args") and not v):
                continue
            out[name] = to_plain(v)
        if isinstance(out.get("locked_joints"), (list, tuple)):
            out["locked_joints"] = list(out["locked_joints"])
        out["given"] = list(self.given)
        return out

    def to_toml(self) -> str:
        """The full configuration as TOML (what ``--print-config`` prints)."""
        import tomli_w

        return tomli_w.dumps(_tomlable(self.to_plain()))

    @classmethod
    def from_plain(cls, d: dict[str, Any], *, where: str = "config") -> Experiment:
        """Build from a plain dict; unknown keys and wrong types are errors naming the key.

        A whole configuration (what :meth:`to_plain` writes, or any table with every key but the
        optional q0, dq0, stop_on_violation, record_every and notes) is taken as it is, its
        ``given`` list kept. A partial table (a file written by hand) gives what it holds: every
        setting it names is given, the rest is the robot's design for its robot, locks and
        controller kind.
        """
        if not isinstance(d, dict) or "given" in d or all(k in d for k in _ALWAYS):
            return cls._from_table(d, where)
        d = dict(d)
        ctrl = d.get("controller")
        kind = "state-feedback"
        if isinstance(ctrl, dict) and "type" in ctrl:
            kind = _kind_name(from_plain({"type": ctrl["type"]}, where=f"{where}.controller"))
        try:
            robot = d.get("robot", "paper-2dof")
            locks = d.get("locked_joints")
            chain = d.get("chain", "")
            if not isinstance(chain, str):
                raise ConfigurationError(f"chain must be a string TIP_LINK or BASE_LINK:TIP_LINK, got {chain!r}")
            files = (
                _strings(d.get("package_dirs", ()), "package_dirs", "folders"),
                _strings(d.get("xacro_args", ()), "xacro_args", "NAME:=VALUE arguments"),
            )
            design = _design(robot, tuple(locks) if isinstance(locks, list) else locks, kind, chain, files)
            filled = _fill_types(d, design)
            exp = cls._from_table(d, where)
            pins = {p for p in _table_paths(d) if p[0] not in ("robot", "given") and p not in filled}
            return exp._rederive(exp, pins)
        except NlinkblnError as exc:
            raise ConfigurationError(f"{where}: {' '.join(str(exc).split())}") from None

    @classmethod
    def _from_table(cls, d: Any, where: str) -> Experiment:
        """The table's settings as they are (missing ones at the dataclass defaults)."""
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
        if "given" in kw:
            kw["given"] = _given_tuple(kw["given"], where=f"{where}.given")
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


#: An experiment file's top-level keys: the dataclass's public fields, in declaration order (one list,
#: read from the class, so a new setting is read, written and replayed without a list to extend).
_TOP_KEYS = tuple(f.name for f in dataclasses.fields(Experiment) if not f.name.startswith("_"))
#: The keys :meth:`Experiment.to_plain` always writes: a table without one of them is partial (its
#: missing settings are the design's).
_ALWAYS = tuple(
    k
    for k in _TOP_KEYS
    if k
    not in ("chain", "package_dirs", "xacro_args", "q0", "dq0", "stop_on_violation", "record_every", "notes", "given")
)
#: The settings (every top-level key but the provenance ``given``).
_SETTINGS = tuple(k for k in _TOP_KEYS if k != "given")
#: The settings a re-derivation replays, in their order (:func:`nlinkbln._provenance.replay_order`).
_REPLAYED = pv.replay_order(Experiment)


def _kind_name(controller: Controller) -> str:
    """The CLI name of a controller's class (``state-feedback``, ..., or ``module:Class``)."""
    return controller_name(type(controller))


#: (robot, locks, kind, file stamp) -> the design (filled by :meth:`Experiment.for_robot`): a
#: re-derivation loads a robot and derives its design once per process
_DESIGNS: dict[tuple[Any, ...], Experiment] = {}


def _design_key(robot: str, locks: Any, kind: str, chain: str = "", files: Any = ((), ())) -> tuple[Any, ...]:
    try:
        st = os.stat(robot)
        stamp: Any = (st.st_mtime_ns, st.st_size)
    except (OSError, ValueError):
        stamp = None
    return (robot, None if locks is None else json.dumps(to_plain(locks), sort_keys=True), kind, stamp, chain, files)


def _design(robot: str, locks: Any, kind: str, chain: str = "", files: Any = ((), ())) -> Experiment:
    """:meth:`Experiment.for_robot` for (robot, locks or None: the default, kind, chain, files: the
    package folders and xacro arguments), no setting given; built-in kinds are derived once per
    process (their warnings said then, once)."""
    kw = {"chain": chain, "package_dirs": files[0], "xacro_args": files[1]}
    if kind not in BUILTIN_KINDS:
        return Experiment.for_robot(robot, locked_joints=locks, controller=kind, **kw)
    key = _design_key(robot, locks, kind, chain, files)
    if key not in _DESIGNS:
        Experiment.for_robot(robot, locked_joints=locks, controller=kind, **kw)  # fills _DESIGNS
    exp = _DESIGNS[key]
    locked = dict(exp.locked_joints) if isinstance(exp.locked_joints, dict) else exp.locked_joints
    return dataclasses.replace(exp, locked_joints=locked, given=())


def _convert(exp: Experiment, path: pv.Path, der: Any, cls: type, given: dict[str, Any]) -> Any:
    """The design's record at ``path`` as class ``cls`` (``given``: the record's given fields):
    a barrier keeps its small-error action (:meth:`Experiment.with_barrier`, the joint-limit barrier
    :meth:`Experiment.with_joint_limits`), a reference and a deadzone are designed for the robot by
    the class's ``design_for`` when it has one, any other record takes the class's defaults."""
    if path == ("controller", "barrier"):
        return _barrier_as(exp, der, cls, given)
    try:
        if path in (("reference",), ("deadzone",)) and hasattr(cls, "design_for"):
            return cls.design_for(exp)  # type: ignore[attr-defined]
        return cls()
    except NlinkblnError:
        raise
    except Exception as exc:  # a class of the user's that cannot be built from its defaults
        raise ConfigurationError(
            f"{pv.dotted(path)}: {cls.__name__} cannot be built from its defaults ({type(exc).__name__}: {exc})"
        ) from None


def _barrier_as(exp: Experiment, der: Any, cls: type, given: dict[str, Any]) -> Any:
    """The design's barrier ``der`` as ``cls``, with the given b (and ``intersect``) already in place."""
    from .barriers import Barrier, JointLimitBarrier

    if not (isinstance(cls, type) and issubclass(cls, Barrier)):
        raise ConfigurationError(f"controller.barrier: {cls.__name__} is not a Barrier")
    b = given.get("b", der.b)
    if isinstance(exp.controller, PDGravity) and cls.constrained:
        raise ConfigurationError(
            f"the pd controller has no barrier term (its b only reports violations); {cls.__name__} needs "
            "model-based, state-feedback or output-feedback"
        )
    if issubclass(cls, JointLimitBarrier):
        new = exp._joint_limit_barrier(b if given.get("intersect", False) else None)
        if not given.get("intersect", False):  # b is then the replaced barrier's (a sweep's b axis), not a bound
            new = dataclasses.replace(new, slope=JointLimitBarrier.from_log_weight(b, der.log_weight()).slope)
        if type(new) is not cls:
            new = cls(**{f.name: getattr(new, f.name) for f in dataclasses.fields(new)})
        return new
    return cls.from_log_weight(b, der.log_weight())


def _start_on(old: Reference, new: Reference, value: Any) -> Any:
    """The new reference's q_d'(0) (rounded as the design rounds it) when ``value`` is the old
    reference's; else None."""
    v = np.asarray(value, dtype=float)
    if v.ndim != 1:
        return None
    try:
        if not pv.same(_rounded_start(old(0.0, v.size)[1]), value):
            return None
        return _rounded_start(new(0.0, v.size)[1])
    except (NlinkblnError, ValueError, TypeError):
        return None


def _same_locks(a: Any, b: Any) -> bool:
    """The same joints locked (a list locks at the default positions, as a table's None does)."""

    def norm(x: Any) -> dict[str, Any]:
        if isinstance(x, dict):
            return {str(k): v for k, v in x.items()}
        return dict.fromkeys((x,) if isinstance(x, str) else tuple(x or ()))

    na, nb = norm(a), norm(b)
    if set(na) != set(nb):
        return False
    return all(na[k] is None or nb[k] is None or na[k] == nb[k] for k in na)


def _resolves(exp: Any, path: pv.Path) -> bool:
    """The path names a setting of ``exp``."""
    node = exp
    for k in path:
        if k == "type":
            return pv.is_record(node)
        if not pv.is_record(node) or k not in pv.record_fields(node):
            return False
        node = getattr(node, k)
    return True


def _get(exp: Any, keys: pv.Path, path: str) -> Any:
    """The setting at ``keys`` (``path`` dotted, for the message)."""
    node = exp
    for i, k in enumerate(keys):
        if not pv.is_record(node) or k not in (pv.record_fields(node) if i else _SETTINGS):
            raise ConfigurationError(f"field {path!r} does not exist; see --print-config for the fields")
        node = getattr(node, k)
    return node


def _set(obj: Any, values: dict[pv.Path, Any]) -> Any:
    """``obj`` with the settings at the paths of ``values`` replaced (the records on the way copied,
    each once: a record's fields that must change together, as lower and upper, do)."""
    groups: dict[str, dict[pv.Path, Any]] = {}
    for keys, v in values.items():
        groups.setdefault(keys[0], {})[keys[1:]] = v
    changes = {k: g[()] if () in g else _set(getattr(obj, k), g) for k, g in groups.items()}
    return dataclasses.replace(obj, **changes)


def _record_class(value: Any, path: str) -> type:
    """The class a ``type`` setting names (a registered record name or ``module:Class``)."""
    from ._serial import _REGISTRY, import_class

    if isinstance(value, type):
        return value
    if not isinstance(value, str):
        raise ConfigurationError(f"{path}: expected a type name (a string), got {value!r}")
    cls = _REGISTRY.get(value) or (import_class(value, what=path) if ":" in value else None)
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise ConfigurationError(
            f"{path}: unknown type {value!r}; known: {', '.join(sorted(_REGISTRY))}, or module:Class"
        )
    return cls


def _strings(v: Any, name: str, what: str) -> tuple[str, ...]:
    """A setting that is a list of strings (one string: a list of one), as a tuple.

    Raises:
        ConfigurationError: Anything else (one line naming the setting).
    """
    if isinstance(v, str):
        v = (v,)
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) and x for x in v):
        raise ConfigurationError(f"{name} must be a list of {what} (strings), got {v!r:.80}")
    return tuple(v)


def _given_tuple(given: Any, *, where: str = "given") -> tuple[str, ...]:
    """The given paths as a sorted tuple of dotted strings, each starting at a setting."""
    if isinstance(given, str) or not isinstance(given, (list, tuple)):
        raise ConfigurationError(f"{where}: expected a list of dotted setting paths, got {given!r:.80}")
    for p in given:
        if not isinstance(p, str) or p.split(".")[0] not in _REPLAYED:
            raise ConfigurationError(
                f"{where}: {p!r} is not a setting's path (it starts with one of {', '.join(_REPLAYED)})"
            )
    return tuple(sorted(set(given)))


def _table_paths(d: dict[str, Any], prefix: pv.Path = ()) -> list[pv.Path]:
    """Every path a (partial) table names: a record's ``type`` and each of its keys."""
    out: list[pv.Path] = []
    for k, v in d.items():
        if isinstance(v, dict) and "type" in v:
            out += [(*prefix, k, "type"), *_table_paths({x: y for x, y in v.items() if x != "type"}, (*prefix, k))]
        else:
            out.append((*prefix, k))
    return out


def _fill_types(d: dict[str, Any], design: Any, prefix: pv.Path = ()) -> set[pv.Path]:
    """Give every record table of a partial table that has no ``type`` the design's class (in
    place); returns the paths of the types filled (derived, not given)."""
    from ._serial import type_name

    filled: set[pv.Path] = set()
    for k, v in list(d.items()):
        rec = getattr(design, k, None)
        if not (isinstance(v, dict) and pv.is_record(rec)):
            continue
        v = d[k] = dict(v)
        if "type" not in v:
            v["type"] = type_name(type(rec))
            filled.add((*prefix, k, "type"))
        if v["type"] == type_name(type(rec)):
            filled |= _fill_types(v, rec, (*prefix, k))
    return filled


def _check_booleans(exp: Experiment) -> None:
    """Refuse a setting that takes true or false but holds anything else (``intersect = "false"``)."""

    def walk(obj: Any, path: str) -> None:
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name, None)
            where = f"{path}.{f.name}" if path else f.name
            if isinstance(f.default, bool) and not isinstance(v, (bool, np.bool_)):
                raise ConfigurationError(f"{where}: expected true or false, got {v!r:.40}")
            if pv.is_record(v):
                walk(v, where)

    for name in ("controller", "deadzone", "disturbance", "reference"):
        walk(getattr(exp, name), name)
    if not isinstance(exp.saturation, (bool, np.bool_)):
        raise ConfigurationError(f"saturation: expected true or false, got {exp.saturation!r:.40}")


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


def __getattr__(name: str) -> Any:
    """The generic design lives in :mod:`nlinkbln.design`; its names stay importable from here."""
    if name in (
        "generic_defaults",
        "DesignWarning",
        "CEILING_SHARE",
        "HOLD_SHARE",
        "OMEGA_MIN",
        "OMEGA_MAX",
        "GENERIC_BOUND",
        "GRAVITY_SHARE",
    ):
        from . import design

        return getattr(design, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
