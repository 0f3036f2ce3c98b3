"""Robot models from URDF through Pinocchio: M, C, G, forward and inverse dynamics.

A :class:`RobotModel` works in *joint coordinates*: one number per actuated joint, so
``q`` and ``dq`` are both in R^n. Pinocchio stores a continuous joint as (cos, sin); the
conversion stays inside this module (:meth:`RobotModel.to_pinocchio`).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ._io import quiet_stderr as _quiet_stderr
from ._urdf_cache import report_for
from .exceptions import RobotModelError
from .urdf import UrdfReport, reduced_model

__all__ = [
    "BUILTIN_ROBOTS",
    "JointInfo",
    "RobotModel",
    "builtin_urdf_dir",
    "example_robot_names",
    "load_robot",
]

#: Joint kinds nlinkbln supports, by Pinocchio short name prefix.
_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_CONTINUOUS = ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned")
_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")


def builtin_urdf_dir() -> Path:
    """The folder holding the built-in URDF files.

    An installed wheel carries them as package data (``nlinkbln/urdf/``, mapped from the
    repository's ``urdf/`` at build time); an editable install or a checkout reads the
    repository's ``urdf/`` itself.
    """
    packaged = importlib.resources.files("nlinkbln") / "urdf"
    if packaged.is_dir():
        return Path(str(packaged))
    return Path(__file__).resolve().parent.parent / "urdf"


#: Built-in robots: name -> URDF file name in :func:`builtin_urdf_dir`.
BUILTIN_ROBOTS: dict[str, str] = {"paper-2dof": "paper_2dof.urdf"}


@dataclass(frozen=True)
class JointInfo:
    """One actuated joint as nlinkbln sees it.

    Attributes:
        name: URDF joint name.
        kind: ``"revolute"``, ``"continuous"`` or ``"prismatic"``.
        lower: Lower position limit [rad or m]; ``-inf`` for continuous joints.
        upper: Upper position limit [rad or m]; ``inf`` for continuous joints.
        velocity_limit: [rad/s or m/s].
        effort_limit: [N m or N].
        damping: Viscous damping from the URDF ``<dynamics>`` tag [N m s/rad or N s/m].
        friction: Coulomb friction from the URDF ``<dynamics>`` tag [N m or N].
        child_mass: Mass of the body this joint moves [kg].
    """

    name: str
    kind: str
    lower: float
    upper: float
    velocity_limit: float
    effort_limit: float
    damping: float
    friction: float
    child_mass: float


@dataclass(eq=False)
class RobotModel:
    """A fixed-base robot with n one-DoF joints, backed by a Pinocchio model.

    Build it with :func:`load_robot` or the ``from_*`` constructors rather than directly.

    Attributes:
        model: The Pinocchio model (after locking joints).
        source: How the robot was named (built-in name, example-robot-data name, or path).
        urdf_path: The URDF file it came from.
        package_dirs: Folders given to search for ``package://`` mesh paths (besides the URDF's
            ancestors and ``ROS_PACKAGE_PATH``, see :func:`nlinkbln.urdf.find_package`).
        urdf_source: The file the user gave when :attr:`urdf_path` is its xacro expansion (its
            folder is where relative mesh paths start); None for a URDF.
        xacro_args: The ``NAME:=VALUE`` arguments of that expansion.
        locked_joints: Joints frozen with Pinocchio's reduced model, name -> position.
        mimic: The model was built with its mimic joints (each follows its leader, which is the
            actuated coordinate; forward dynamics then by CRBA and RNEA, see :attr:`aba`).
    """

    model: Any
    source: str
    urdf_path: Path
    package_dirs: tuple[str, ...] = ()
    locked_joints: dict[str, float] = field(default_factory=dict)
    auto_locked: tuple[str, ...] = ()
    report: UrdfReport | None = field(default=None, repr=False)
    mimic: bool = False
    full_model: Any = field(default=None, repr=False)
    #: With a ``chain``: one line naming the joints kept and those locked (:func:`chain_joints`).
    chain_summary: str = ""
    urdf_source: Path | None = None
    xacro_args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.data = self.model.createData()
        # a mimic joint (Pinocchio's JointModelMimic, nv = 0) follows its leader: not a coordinate
        self._actuated = [j for j in range(1, self.model.njoints) if self.model.joints[j].nv > 0]
        #: Mimic joints of the model: name -> leader (their motion is the leader's, scaled).
        self.mimic_joints = {
            self.model.names[j]: (self.report.mimic.get(self.model.names[j], ("?",))[0] if self.report else "?")
            for j in range(1, self.model.njoints)
            if self.model.joints[j].nv == 0
        }
        #: With mimic joints, M, C and forward dynamics through the model without them (q_full = S q + c):
        #: Pinocchio's CRBA of a mimic model adds into a reused Data (M drifts at every call), its
        #: Coriolis matrix keeps the leader's part only, and its ABA does not take mimic joints.
        self._projection = _MimicProjection(self) if self.mimic_joints else None
        #: Forward dynamics (model, data, q, v, tau) -> q'': Pinocchio's ABA, or, with mimic joints,
        #: q'' = (S^T M_full S)^-1 (tau - S^T RNEA_full(S q + c, S v, 0)) (:class:`_MimicProjection`).
        self.aba = pin.aba if self._projection is None else self._projection.forward
        #: The Coriolis matrix (model, data, q, v) -> C: Pinocchio's, or, with mimic joints,
        #: S^T C_full(S q + c, S v) S.
        self.coriolis = pin.computeCoriolisMatrix if self._projection is None else self._projection.coriolis
        self.joints: tuple[JointInfo, ...] = tuple(self._joint_infos())
        self.n = len(self.joints)
        if self.n == 0:
            raise RobotModelError(
                f"{self.urdf_path}: "
                + (
                    f"no actuated joint left after locking {', '.join(sorted(self.locked_joints))}"
                    if self.locked_joints
                    else "has no revolute, continuous or prismatic joint (only fixed ones)"
                )
                + "; nlinkbln needs at least one to control"
            )
        self._continuous = np.array([j.kind == "continuous" for j in self.joints])
        self._idx_q = np.array([self.model.joints[i].idx_q for i in self._actuated])
        self._idx_q_c = np.ascontiguousarray(self._idx_q, dtype=np.int64)
        self._continuous_c = self._continuous.astype(np.int64)
        self.joint_names = tuple(j.name for j in self.joints)
        #: Leader -> the range its mimic joints leave it (:attr:`lower_limits`), where that differs
        #: from its URDF range; and leader -> why its mimic joints leave it none (its range is then
        #: kept, and ``--bound joint-limits`` refuses the robot).
        self.narrowed: dict[str, tuple[float, float]] = {}
        self.range_conflicts: dict[str, str] = {}
        self._lower, self._upper = self._ranges()

    # ------------------------------------------------------------------ building
    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike[str],
        *,
        locked_joints: Sequence[str] | Mapping[str, float] | None = (),
        unlocked: Sequence[str] = (),
        also_locked: Sequence[str] = (),
        package_dirs: Sequence[str] = (),
        source: str | None = None,
        chain: str | None = None,
        xacro_args: Sequence[str] = (),
    ) -> RobotModel:
        """Load a fixed-base robot from a URDF file (or a xacro file, expanded first).

        Args:
            path: URDF file. Meshes are resolved relative to it and through ``package://``. A
                xacro file (``.xacro``, or the xacro namespace in its XML) is expanded with the
                ``xacro`` package (``pip install nlinkbln[xacro]``; without it, one line saying
                how to expand it).
            locked_joints: Joint names to freeze at 0 (or their limit's midpoint when 0 is
                outside the limits), or a mapping name -> position. None: the gripper and
                finger joints (:attr:`nlinkbln.urdf.UrdfReport.grippers`).
            unlocked: Joints to keep free that ``locked_joints`` (or its default) would lock.
            also_locked: Joints to lock besides ``locked_joints`` (or its default).
            package_dirs: Folders to search for ``package://`` packages first (each a package,
                its parent, or a folder above it); then the URDF's ancestors and ``ROS_PACKAGE_PATH``.
            source: How the user named the robot (kept for saved results).
            chain: ``"TIP_LINK"`` or ``"BASE_LINK:TIP_LINK"``: keep the joints on the path from
                the base link (default the root) to the tip link, lock every other joint at its
                default pose (:func:`chain_joints`); the lock arguments apply on top of that.
                ``locked_joints``, ``unlocked`` and ``also_locked`` take names, comma lists and
                glob patterns (``"l_*,head_*"``).
            xacro_args: ``NAME:=VALUE`` arguments of a xacro file (``--xacro-arg``); given for a
                URDF, they are ignored with a warning.

        Raises:
            RobotModelError: Missing or malformed file, unsupported joint, a revolute or
                prismatic joint without ``<limit>``, an unlocked mimic joint, a joint that moves
                no mass, an unknown locked joint, a package folder that is not a folder, a xacro
                file that cannot be expanded. Each names the file and the joint.
        """
        from . import _xacro

        given = _urdf_file(path)
        dirs = _package_folders(package_dirs)
        args = (xacro_args,) if isinstance(xacro_args, str) else tuple(xacro_args)
        urdf = given
        if _xacro.is_xacro(given):
            urdf = _xacro.expand(given, args, dirs)
        elif args:
            _xacro.parse_args(args)
            warnings.warn(
                f"{given} is not a xacro file; its xacro arguments {', '.join(args)} are ignored", stacklevel=2
            )
            args = ()
        kw = {"locked_joints": locked_joints, "unlocked": unlocked, "also_locked": also_locked, "chain": chain}
        try:
            robot = cls._from_file(urdf, dirs, source or str(given), base=given.parent, **kw)
        except RobotModelError as exc:
            if urdf == given:
                if _xacro.looks_like_xacro(given) or "$(" in str(exc) or "${" in str(exc):  # e.g. $(optenv ...) left in
                    raise RobotModelError(
                        f"{' '.join(str(exc).split())}; the file holds xacro (${{...}}, $(...)): rename it .xacro "
                        "to expand it with the xacro package"
                    ) from None
                raise
            raise RobotModelError(str(exc).replace(str(urdf), f"{given} (as xacro expands it)")) from None
        if urdf != given:
            robot.urdf_source, robot.xacro_args = given.resolve(), args
        return robot

    @classmethod
    def _from_file(
        cls,
        urdf: Path,
        dirs: tuple[str, ...],
        source: str,
        *,
        base: Path,
        locked_joints: Any,
        unlocked: Sequence[str],
        also_locked: Sequence[str],
        chain: str | None,
    ) -> RobotModel:
        """The body of :meth:`from_urdf` for a URDF file (``base``: where its meshes are searched from)."""
        report = report_for(urdf, dirs, base)  # checks the XML and the tree before anything walks it (or kept)
        if report.no_limit:
            name = report.no_limit[0]
            jtype = report.joint_types[name]
            raise RobotModelError(
                f"{urdf}: joint {name!r} is {jtype} but has no <limit>; add "
                '<limit lower="..." upper="..." effort="..." velocity="..."/>'
                + (" or make it continuous" if jtype == "revolute" else "")
            )
        locked_joints, auto, path, moving = _requested_locks(report, locked_joints, unlocked, also_locked, chain)
        free_mimic = _mimic_locks(report, locked_joints, urdf)
        with _quiet_stderr() as said:
            try:
                model = pin.buildModelFromUrdf(str(urdf), mimic=bool(free_mimic))
            except Exception as exc:  # pinocchio raises bare ValueError/RuntimeError
                first = said().strip().splitlines()
                why = _one_line(exc) + (f" (urdfdom: {first[0].removeprefix('Error:').strip()})" if first else "")
                raise RobotModelError(f"{urdf}: Pinocchio could not read it: {why}") from None
        _check_joint_kinds(model, urdf)
        locked = _resolve_locked(model, locked_joints, urdf)
        for name, (leader, mult, off) in report.mimic.items():  # a locked leader holds its mimics
            if leader in locked and name not in free_mimic:
                locked[name] = mult * locked[leader] + off
                jm = model.joints[model.getJointId(name)]
                lo, hi = float(model.lowerPositionLimit[jm.idx_q]), float(model.upperPositionLimit[jm.idx_q])
                if lo < hi and not lo <= locked[name] <= hi:
                    raise RobotModelError(
                        f"{urdf}: locking {leader!r} at {locked[leader]:g} holds its mimic joint {name!r} at "
                        f"{locked[name]:g}, outside its range [{lo:g}, {hi:g}]; lock {leader!r} elsewhere"
                    )
        _refuse_massless(report, locked, urdf)
        full = None
        if free_mimic:  # every joint a coordinate, for what Pinocchio's mimic support lacks (C)
            with _quiet_stderr():
                full = pin.buildModelFromUrdf(str(urdf))
            if locked:
                full = reduced_model(full, locked)
        if locked:
            model = reduced_model(model, locked)
        auto = tuple(j for j in auto if j in locked)
        summary = (
            _chain_summary(chain, [*path, *(j for j in moving if j not in path)], locked, free_mimic) if chain else ""
        )
        return cls(
            model=model,
            source=source,
            urdf_path=urdf.resolve(),
            package_dirs=dirs,
            locked_joints=locked,
            auto_locked=auto,
            report=report,
            mimic=bool(free_mimic),
            full_model=full,
            chain_summary=summary,
        )

    @classmethod
    def builtin(
        cls,
        name: str,
        *,
        locked_joints: Sequence[str] | Mapping[str, float] | None = (),
        unlocked: Sequence[str] = (),
        also_locked: Sequence[str] = (),
        chain: str | None = None,
    ) -> RobotModel:
        """Load a built-in robot by name (see :data:`BUILTIN_ROBOTS`); the lock and chain arguments as for
        :meth:`from_urdf`."""
        if name not in BUILTIN_ROBOTS:
            raise RobotModelError(f"unknown built-in robot {name!r}; known: {', '.join(BUILTIN_ROBOTS)}")
        return cls.from_urdf(
            builtin_urdf_dir() / BUILTIN_ROBOTS[name],
            locked_joints=locked_joints or (),
            unlocked=unlocked,
            also_locked=also_locked,
            source=name,
            chain=chain,
        )

    @classmethod
    def from_example_robot_data(
        cls,
        name: str,
        *,
        locked_joints: Sequence[str] | Mapping[str, float] | None = None,
        unlocked: Sequence[str] = (),
        also_locked: Sequence[str] = (),
        chain: str | None = None,
    ) -> RobotModel:
        """Load a fixed-base robot of the example-robot-data package by its loader name.

        By default (``locked_joints=None``) its gripper and finger joints are locked
        (:attr:`nlinkbln.urdf.UrdfReport.grippers`); ``unlocked`` keeps some of them free.
        ``chain``: as for :meth:`from_urdf`.
        """
        urdf, dirs = _example_robot_urdf(name, chain=bool(chain))
        robot = cls.from_urdf(
            urdf,
            locked_joints=locked_joints,
            unlocked=unlocked,
            also_locked=also_locked,
            package_dirs=dirs,
            source=name,
            chain=chain,
        )
        robot._installed = True  # its package folders are the installed package's, not the user's
        return robot

    # --------------------------------------------------------------- coordinates
    def to_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Joint coordinates (n,) -> Pinocchio configuration (nq,)."""
        from ._integrate import to_configuration

        q = np.ascontiguousarray(q, dtype=float)
        if self.model.nq == self.n:
            return q.copy()
        out = np.empty(self.model.nq)
        to_configuration(self._idx_q_c, self._continuous_c, q, out)
        return out

    def from_pinocchio(self, q_pin: np.ndarray) -> np.ndarray:
        """Pinocchio configuration (nq,) -> joint coordinates (n,)."""
        out = np.empty(self.n)
        for k in range(self.n):
            i = self._idx_q[k]
            out[k] = math.atan2(q_pin[i + 1], q_pin[i]) if self._continuous[k] else q_pin[i]
        return out

    def _check(self, name: str, v: Any) -> np.ndarray:
        a = np.asarray(v, dtype=float)
        if a.shape != (self.n,):
            raise RobotModelError(f"{name} must have shape ({self.n},) for {self.source}, got {a.shape}")
        return a

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix M(q) [kg m^2], symmetric positive definite (CRBA; with mimic
        joints S^T M_full(S q + c) S, see :attr:`aba`)."""
        qp = self.to_pinocchio(self._check("q", q))
        if self._projection is not None:
            return self._projection.mass(qp)
        return _symmetric(pin.crba(self.model, self.data, qp))

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, dq), the Christoffel form (M' - 2C skew)."""
        qp = self.to_pinocchio(self._check("q", q))
        return np.array(self.coriolis(self.model, self.data, qp, self._check("dq", dq)))

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalized gravity G(q) [N m or N]."""
        return pin.computeGeneralizedGravity(self.model, self.data, self.to_pinocchio(self._check("q", q))).copy()

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations q'' = M^-1 (tau - C dq - G) (ABA). No damping: see :class:`Plant`."""
        qp = self.to_pinocchio(self._check("q", q))
        return np.array(self.aba(self.model, self.data, qp, self._check("dq", dq), self._check("tau", tau)))

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Joint torques M q'' + C dq + G (RNEA)."""
        qp = self.to_pinocchio(self._check("q", q))
        return pin.rnea(self.model, self.data, qp, self._check("dq", dq), self._check("ddq", ddq)).copy()

    # --------------------------------------------------------------------- info
    @property
    def lower_limits(self) -> np.ndarray:
        """Lower position limits (n,) [rad or m]: the URDF's, narrowed on a mimic leader so that its
        mimic joints stay in their ranges too (see :attr:`narrowed`)."""
        return self._lower.copy()

    @property
    def upper_limits(self) -> np.ndarray:
        """Upper position limits (n,) [rad or m] (see :attr:`lower_limits`)."""
        return self._upper.copy()

    def _ranges(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper): each leader's range intersected with its mimic joints' ranges mapped back
        through q_f = m q_l + o (an interval [lo_f, hi_f] gives q_l in [(lo_f - o)/m, (hi_f - o)/m],
        the ends swapped when m < 0), filling :attr:`narrowed` and :attr:`range_conflicts`. A URDF
        range that is empty (lower >= upper: a placeholder) constrains nothing."""
        lo, hi = self.lower_limits_urdf(), self.upper_limits_urdf()
        if self._projection is None or self.report is None:
            return lo, hi
        col = {name: k for k, name in enumerate(self.joint_names)}
        for follower, (leader, mult, off) in self.report.mimic.items():
            if follower not in self.mimic_joints:
                continue
            k = col[leader]
            flo, fhi = self._projection.range_of(follower)
            if not flo < fhi:
                continue  # a placeholder range
            if mult == 0.0:
                a, b = (-math.inf, math.inf) if flo <= off <= fhi else (math.inf, -math.inf)
            else:
                a, b = sorted(((flo - off) / mult, (fhi - off) / mult))
            own = (lo[k], hi[k]) if lo[k] < hi[k] else (-math.inf, math.inf)
            new = (max(own[0], a), min(own[1], b))
            if not new[0] < new[1]:
                self.range_conflicts[leader] = (
                    f"{self.urdf_path}: joint {follower!r} (q = {mult:g} q_{leader} + {off:g}) has the range "
                    f"[{flo:g}, {fhi:g}], which no position of {leader!r} in [{lo[k]:g}, {hi[k]:g}] reaches; "
                    f"fix the ranges or the <mimic> in the URDF, or lock {leader!r}"
                )
            elif new != (lo[k], hi[k]):
                lo[k], hi[k] = new
                self.narrowed[leader] = (float(new[0]), float(new[1]))
        return lo, hi

    def lower_limits_urdf(self) -> np.ndarray:
        """The URDF's own lower position limits (n,) [rad or m], before :attr:`lower_limits` narrows them."""
        return np.array([j.lower for j in self.joints])

    def upper_limits_urdf(self) -> np.ndarray:
        """The URDF's own upper position limits (n,) [rad or m]."""
        return np.array([j.upper for j in self.joints])

    @property
    def damping(self) -> np.ndarray:
        """Viscous joint damping (n,) from the URDF. With mimic joints, a leader's is the diagonal of
        S^T D_full S: its own plus each follower's d_f times its multiplier squared (a follower turns at
        m q_l', so its damper takes d_f m^2 q_l'^2 of power; S^T D_full S is diagonal, a full joint
        following one leader)."""
        if self._projection is not None:
            return self._projection.damping()
        return np.array([j.damping for j in self.joints])

    @property
    def effort_limits(self) -> np.ndarray:
        """Effort limits (n,) from the URDF."""
        return np.array([j.effort_limit for j in self.joints])

    def visual_model(self, visual: str = "auto") -> tuple[Any, Any]:
        """(model, visual GeometryModel), reduced like :attr:`model`.

        Args:
            visual: ``"meshes"``: the URDF's visuals (meshes resolved as urdfdom does: relative to
                the URDF, ``file://`` relative or absolute, ``package://`` through
                :attr:`package_dirs`); ``"skeleton"``: the fallback drawn from the model
                (:meth:`skeleton_model`); ``"auto"`` (default): the URDF's visuals, with every link
                whose mesh is missing or cannot be read drawn as the skeleton instead (those links
                are in :attr:`fallback_links` afterwards). OBJ meshes are normalised on the way in
                (trimesh: faces with and without texture coordinates mixed in one file are not
                drawn by the browser's loader).

        Raises:
            RobotModelError: ``"meshes"`` and a mesh cannot be found or read; an unknown ``visual``.
        """
        from .meshes import visual_model

        return visual_model(self, visual)

    def with_scaled_inertias(self, factors: Any) -> RobotModel:
        """A copy whose body k (after locking) has mass and rotational inertia times factors[k]."""
        f = np.asarray(factors, dtype=float)
        if f.shape != (self.model.njoints - 1,) or np.any(~(f > 0)):
            raise RobotModelError(f"need {self.model.njoints - 1} positive factors, got {f.tolist()}")
        models = []
        for base in (self.model, self.full_model):
            if base is None:
                models.append(None)
                continue
            model = base.copy()
            for k in range(1, model.njoints):  # the same bodies in both (a mimic joint is still a joint)
                inertia = model.inertias[k]
                model.inertias[k] = pin.Inertia(inertia.mass * f[k - 1], inertia.lever, inertia.inertia * f[k - 1])
            models.append(model)
        return dataclasses.replace(self, model=models[0], full_model=models[1])

    def missing_mesh_links(self) -> list[str]:
        """Links whose visual meshes do not resolve (their recording falls back to the skeleton)."""
        if self.report is None:
            return []
        return sorted({m.link for m in self.report.missing_meshes})

    def skeleton_model(self) -> Any:
        """A visual GeometryModel drawn from the model itself, for URDFs whose meshes are absent.

        Each link is a capsule from its joint's origin to each child joint's origin (or to its
        centre of mass at the end of the chain), and its inertia an ellipsoid of the same mass
        and inertia (semi-axes a_k^2 = 5 (tr I - 2 I_k) / (2 m) on the principal axes), at the
        centre of mass, in the URDF's colour where it gives one.
        """
        from .meshes import skeleton_model

        return skeleton_model(self)

    def spec(self) -> dict[str, Any]:
        """What :func:`load_robot` needs to load this robot again (its package folders and xacro
        arguments when it has any)."""
        out: dict[str, Any] = {"robot": self.source, "locked_joints": dict(self.locked_joints)}
        if self.xacro_args:
            out["xacro_args"] = list(self.xacro_args)
        if self.package_dirs and not getattr(self, "_installed", False):
            out["package_dirs"] = list(self.package_dirs)
        return out

    def describe(self) -> str:
        """A human-readable table of the joints (what ``nlinkbln info`` prints)."""
        lines = [f"{self.source}: {self.n} actuated joint{'s' if self.n != 1 else ''} (URDF {self.urdf_path})"]
        lines.append(self.root_note())
        note = EXAMPLE_ROBOT_NOTES.get(self.source)
        if note:
            lines.append(f"note: {note}")
        if self.locked_joints:
            lines.append("locked: " + ", ".join(f"{k}={v:g}" for k, v in self.locked_joints.items()))
        if self.auto_locked:
            lines.append(f"({self.default_locks_line()}; --unlock NAME keeps one)")
        w = max(24, *(len(j.name) + 2 for j in self.joints))
        lines.append(
            f"{'joint':<{w}}{'type':<12}{'lower':>9}{'upper':>9}{'vel':>8}{'effort':>9}{'damping':>9}{'mass kg':>9}"
        )
        for j in self.joints:
            effort = "none" if not (np.isfinite(j.effort_limit) and j.effort_limit > 0) else f"{j.effort_limit:.3g}"
            lines.append(
                f"{j.name:<{w}}{j.kind:<12}{j.lower:>9.3g}{j.upper:>9.3g}{j.velocity_limit:>8.3g}"
                f"{effort:>9}{j.damping:>9.3g}{j.child_mass:>9.3g}"
            )
        total = sum(self.model.inertias[i].mass for i in range(1, self.model.njoints))
        lines.append(
            f"total moving mass {total:.3f} kg, gravity {tuple(float(g) for g in self.model.gravity.linear)} m/s^2"
        )
        for leader, (lo, hi) in self.narrowed.items():
            lines.append(
                f"range of {leader!r} narrowed to [{lo:.4g}, {hi:.4g}] so that its mimic joints stay in theirs"
            )
        lines.extend(f"warning: {why.split(': ', 1)[1]}" for why in self.range_conflicts.values())
        singular = singular_motion_advice(self, self.nominal_pose())
        if singular:
            lines.append(f"warning: {singular.split(': ', 1)[1]}")
        if self.report is not None:
            lines.extend(self.report.lines(skip=set(self.locked_joints)))
        return "\n".join(lines)

    def default_locks_line(self) -> str:
        """What the defaults locked, in one line: each hand found by structure with its joints, and
        the other gripper and finger joints ("" when nothing was)."""
        hands = self.report.hand_line(self.auto_locked) if self.report is not None else ""
        in_hands = {j for js in self.report.hands.values() for j in js} if hands and self.report else set()
        rest = [j for j in self.auto_locked if j not in in_hands]
        said = [f"hands locked by default: {hands}"] if hands else []
        if rest:
            said.append(f"gripper/finger joints locked by default: {', '.join(rest)}")
        return "; ".join(said)

    def nominal_pose(self) -> np.ndarray:
        """q = 0, clipped into each joint's range (a range that excludes 0: its midpoint)."""
        lo, hi = self.lower_limits, self.upper_limits
        finite = np.isfinite(lo) & np.isfinite(hi)
        mid = 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0))
        return np.where((lo <= 0) & (hi >= 0), 0.0, mid)

    def root_note(self) -> str:
        """One line: the root link is bolted to the world (nlinkbln simulates fixed-base robots)."""
        root = self.report.root if self.report is not None and self.report.root else "the root link"
        return (
            f"base: {root!r} is fixed to the world (nlinkbln simulates fixed-base robots; a legged, wheeled or "
            "humanoid robot runs as if bolted down by that link)"
        )

    def _joint_infos(self) -> list[JointInfo]:
        m = self.model
        out = []
        for jid in self._actuated:
            jm = m.joints[jid]
            short = jm.shortname()
            iq, iv = jm.idx_q, jm.idx_v
            if short in _CONTINUOUS:
                kind, lo, hi = "continuous", -math.inf, math.inf
            else:
                kind = "prismatic" if short in _PRISMATIC else "revolute"
                lo, hi = float(m.lowerPositionLimit[iq]), float(m.upperPositionLimit[iq])
            out.append(
                JointInfo(
                    name=m.names[jid],
                    kind=kind,
                    lower=lo,
                    upper=hi,
                    velocity_limit=float(m.velocityLimit[iv]),
                    effort_limit=float(m.effortLimit[iv]),
                    damping=float(m.damping[iv]),
                    friction=float(m.friction[iv]),
                    child_mass=float(m.inertias[jid].mass),
                )
            )
        return out


# ---------------------------------------------------------------------- loading
def example_robot_names(*, fixed_base_only: bool = True) -> list[str]:
    """Names of the example-robot-data robots (by default only the fixed-base ones)."""
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError:  # pragma: no cover - a dependency
        return []
    return sorted(
        name
        for name, loader in ROBOTS.items()
        if getattr(loader, "urdf_filename", "") and not (fixed_base_only and loader.free_flyer)
    )


def _example_robot_urdf(name: str, *, chain: bool = False) -> tuple[Path, tuple[str, ...]]:
    """(URDF, package folders) of an example-robot-data robot; a floating-base one only with a
    ``chain`` (its root link is then bolted to the world, as for any URDF path)."""
    from example_robot_data.robots_loader import ROBOTS
    from example_robot_data.utils import getModelPath

    loader = ROBOTS.get(name)
    if loader is None:
        raise RobotModelError(
            f"unknown robot {name!r}: not a built-in ({', '.join(BUILTIN_ROBOTS)}), not an "
            f"example-robot-data name (fixed-base ones: {', '.join(example_robot_names())}), "
            "and no such URDF file"
        )
    if loader.free_flyer and not chain:
        raise RobotModelError(
            f"example-robot-data robot {name!r} has a floating base; nlinkbln controls fixed-base "
            f"manipulators (try one of: {', '.join(example_robot_names())}, or give --chain TIP_LINK to "
            "control one limb of it with its root bolted to the world)"
        )
    if not loader.urdf_filename:
        raise RobotModelError(f"example-robot-data robot {name!r} ships no URDF (only SDF)")
    rel = os.path.join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    try:
        root = getModelPath(rel)
    except OSError:
        raise RobotModelError(f"example-robot-data robot {name!r}: its file {rel} is not installed") from None
    return Path(root, rel), (str(Path(root, "../..").resolve()), str(Path(root).resolve()))


def load_robot(
    spec: str | os.PathLike[str],
    *,
    locked_joints: Sequence[str] | Mapping[str, float] | None = None,
    unlocked: Sequence[str] = (),
    also_locked: Sequence[str] = (),
    chain: str | None = None,
    package_dirs: Sequence[str | os.PathLike[str]] = (),
    xacro_args: Sequence[str] = (),
) -> RobotModel:
    """Load a robot by built-in name, example-robot-data name or URDF (or xacro) path.

    Args:
        spec: ``"paper-2dof"``, an example-robot-data name such as ``"ur5"`` or ``"panda"``,
            or a path to a URDF file.
        locked_joints: Joints to freeze (names, or name -> position). None (default): the
            gripper and finger joints (:attr:`nlinkbln.urdf.UrdfReport.grippers`: Panda's fingers,
            a mimic group at the end of the chain), whatever the source, unless nothing else
            would be left; ``unlocked`` keeps some. An empty list locks nothing.
        unlocked: Joints to keep free that the default would lock.
        also_locked: Joints to lock besides those (what ``--lock`` adds on the command line).
        chain: ``"TIP_LINK"`` or ``"BASE_LINK:TIP_LINK"``: only the joints on that path stay
            free (see :meth:`RobotModel.from_urdf`).
        package_dirs: Folders to search first for ``package://`` packages (``--package-dir``);
            for a URDF path only (a named robot's meshes are its package's).
        xacro_args: ``NAME:=VALUE`` arguments for a xacro file (``--xacro-arg``).

    Returns:
        The :class:`RobotModel`.

    Raises:
        RobotModelError: With the file or joint named, for every way loading can fail.

    Example:
        >>> robot = load_robot("panda")  # its two finger joints are locked by default
        >>> robot.n
        7
    """
    s = os.fspath(spec)
    kw: dict[str, Any] = {"unlocked": unlocked, "also_locked": also_locked, "chain": chain}
    if s in BUILTIN_ROBOTS:
        _package_folders(package_dirs)
        if xacro_args:
            warnings.warn(f"robot {s!r} is not a xacro file; its xacro arguments are ignored", stacklevel=2)
        return RobotModel.builtin(s, locked_joints=locked_joints, **kw)
    try:  # a folder of the working folder named as an example robot ("ur5") does not shadow it
        exists = Path(s).is_file() or (Path(s).is_dir() and s not in example_robot_names(fixed_base_only=False))
    except (OSError, ValueError):
        exists = True  # from_urdf names the problem
    if s.lower().endswith((".urdf", ".xml", ".xacro")) or os.sep in s or exists:
        return RobotModel.from_urdf(
            s, locked_joints=locked_joints, package_dirs=package_dirs, xacro_args=xacro_args, **kw
        )
    _package_folders(package_dirs)  # checked all the same: a bad folder is a mistake
    if xacro_args:
        warnings.warn(f"robot {s!r} is not a xacro file; its xacro arguments are ignored", stacklevel=2)
    return RobotModel.from_example_robot_data(s, locked_joints=locked_joints, **kw)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _symmetric(M: np.ndarray) -> np.ndarray:
    """CRBA fills the upper triangle only: the whole symmetric matrix."""
    return np.triu(M) + np.triu(M, 1).T


class _MimicProjection:
    """The dynamics of a model with mimic joints, through the model with every joint a coordinate.

    The full configuration is q_full = S q + c (a free joint's column of S is its unit vector, a mimic
    joint's row holds its multiplier at its leader's column, c its offset), so that M = S^T M_full S,
    C = S^T C_full S and h = S^T h_full with q_full' = S q' and q_full'' = S q''. Each call runs on
    the full model's own Data, which CRBA overwrites (on a mimic model it adds into it).
    """

    def __init__(self, robot: RobotModel) -> None:
        full, report = robot.full_model, robot.report
        if full is None or report is None:
            raise RobotModelError(f"{robot.urdf_path}: a model with mimic joints needs its full model")
        self.full, self.fdata = full, full.createData()
        model = robot.model
        col = {model.names[j]: k for k, j in enumerate(robot._actuated)}
        S, c = np.zeros((full.nv, len(col))), np.zeros(full.nv)
        for jid in range(1, full.njoints):
            name, jm = full.names[jid], full.joints[jid]
            if jm.nq != 1:
                raise RobotModelError(f"{robot.urdf_path}: mimic groups with continuous joints are not supported")
            if name in col:
                S[jm.idx_v, col[name]] = 1.0
            else:
                leader, mult, off = report.mimic[name]
                S[jm.idx_v, col[leader]], c[jm.idx_v] = mult, off
        self.S, self.c, self.St = S, c, np.ascontiguousarray(S.T)
        self.idx = np.array([model.joints[j].idx_q for j in robot._actuated])
        self.zero = np.zeros(full.nv)

    def damping(self) -> np.ndarray:
        """diag(S^T D_full S): the viscous damping of every joint of the full model, on its leader."""
        return (self.S**2).T @ np.asarray(self.full.damping)

    def range_of(self, name: str) -> tuple[float, float]:
        """A joint's (lower, upper) in the full model (a mimic joint's own URDF range)."""
        iq = self.full.joints[self.full.getJointId(name)].idx_q
        return float(self.full.lowerPositionLimit[iq]), float(self.full.upperPositionLimit[iq])

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M(q) = S^T M_full(S q + c) S from the mimic model's configuration q."""
        Mf = _symmetric(pin.crba(self.full, self.fdata, self.S @ np.asarray(q)[self.idx] + self.c))
        return self.St @ Mf @ self.S

    def coriolis(self, model: Any, data: Any, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, v) = S^T C_full(S q + c, S v) S (``model`` and ``data`` unused: the call of Pinocchio's)."""
        qf = self.S @ np.asarray(q)[self.idx] + self.c
        return self.St @ pin.computeCoriolisMatrix(self.full, self.fdata, qf, self.S @ v) @ self.S

    def forward(self, model: Any, data: Any, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q'' = M^-1 (tau - S^T RNEA_full(S q + c, S v, 0)) (``model``, ``data``: as for Pinocchio's ABA)."""
        qf = self.S @ np.asarray(q)[self.idx] + self.c
        Mf = _symmetric(pin.crba(self.full, self.fdata, qf))
        h = self.St @ pin.rnea(self.full, self.fdata, qf, self.S @ v, self.zero)
        return np.linalg.solve(self.St @ Mf @ self.S, np.asarray(tau) - h)


def _check_joint_kinds(model: Any, urdf: Path) -> None:
    for jid in range(1, model.njoints):
        short = model.joints[jid].shortname()
        if short == "JointModelMimic":
            continue
        if short not in _REVOLUTE + _CONTINUOUS + _PRISMATIC or model.joints[jid].nv != 1:
            raise RobotModelError(
                f"{urdf}: joint {model.names[jid]!r} ({short}) is not a one-DoF revolute, continuous or prismatic joint"
            )


#: What a user of an example-robot-data name should know about the model it loads.
EXAMPLE_ROBOT_NOTES = {
    "ur3": "example-robot-data's 'ur3' loads ur5_robot.urdf, the UR5 model (ur3_gripper and ur3_limited are UR3s)",
}


def _package_folders(package_dirs: Sequence[str | os.PathLike[str]]) -> tuple[str, ...]:
    """The package folders given (``--package-dir``), as absolute paths, each checked to be a folder.

    Raises:
        RobotModelError: One that is not a folder (one line naming it).
    """
    if isinstance(package_dirs, (str, os.PathLike)):
        package_dirs = (package_dirs,)
    out = []
    for d in package_dirs:
        if not isinstance(d, (str, os.PathLike)):
            raise RobotModelError(f"a package folder must be a path, got {d!r:.80}")
        p = Path(d).expanduser()
        try:
            ok = p.is_dir()
        except (OSError, ValueError):
            ok = False
        if not ok:
            raise RobotModelError(
                f"package folder {str(d)!r:.200} is not a folder; give --package-dir the folder holding the "
                "package (or the package itself)"
            )
        out.append(os.path.abspath(p))
    return tuple(dict.fromkeys(out))


def _mimic_locks(report: UrdfReport, locked_joints: Any, urdf: Path) -> dict[str, tuple[str, float, float]]:
    """The mimic joints that stay free and follow their leader.

    A locked leader locks its mimic joints too (at multiplier q_leader + offset). A mimic joint
    locked while its leader is free is refused, and so is a model mixing free and locked mimic
    groups (Pinocchio cannot reduce a leader of a mimic model).
    """
    names = {locked_joints} if isinstance(locked_joints, str) else set(locked_joints or ())
    free = {m: v for m, v in report.mimic.items() if m not in names and v[0] not in names}
    for m, (leader, _, _) in report.mimic.items():
        if m in names and leader not in names:
            raise RobotModelError(
                f"{urdf}: joint {m!r} mimics {leader!r}, which is free; lock the leader (--lock {leader}) to hold "
                f"both, or neither (the mimic joint follows it)"
            )
    if free and any(v[0] in names for v in report.mimic.values()):
        groups = sorted({v[0] for v in report.mimic.values()})
        raise RobotModelError(
            f"{urdf}: some mimic leaders are locked and some are free ({', '.join(groups)}); lock all of them or none"
        )
    return free


def _urdf_file(path: str | os.PathLike[str]) -> Path:
    """The URDF file ``path`` names, or one line saying why it cannot be read (a folder, missing,
    a name the file system refuses)."""
    urdf = Path(path).expanduser()
    try:
        is_dir, is_file = urdf.is_dir(), urdf.is_file()
    except (OSError, ValueError) as exc:  # a name too long for the file system, a NUL byte
        why = getattr(exc, "strerror", None) or _one_line(exc)[:120]
        raise RobotModelError(f"URDF path {str(urdf)[:80]!r}... cannot be read: {why}") from None
    if is_dir:
        raise RobotModelError(f"{str(urdf)!r} is a directory; give the path of a .urdf file inside it")
    if not is_file:
        raise RobotModelError(
            f"URDF file {str(urdf)!r} does not exist; give a path to a .urdf file, "
            f"a built-in name ({', '.join(BUILTIN_ROBOTS)}) or an example-robot-data name"
        )
    return urdf


def _resolve_locked(model: Any, locked: Sequence[str] | Mapping[str, float], urdf: Path) -> dict[str, float]:
    if isinstance(locked, str):
        locked = [locked]
    items = locked.items() if isinstance(locked, Mapping) else ((name, None) for name in locked)
    out: dict[str, float] = {}
    known = [model.names[j] for j in range(1, model.njoints)]
    for name, value in items:
        if name not in known:
            raise RobotModelError(f"{urdf}: cannot lock joint {name!r}: no such joint (joints: {', '.join(known)})")
        jm = model.joints[model.getJointId(name)]
        if jm.nq == 2:  # continuous: any angle, 0 by default; no range to check
            out[name] = _lock_value(name, 0.0 if value is None else value, urdf, "angle [rad]")
            continue
        lo, hi = float(model.lowerPositionLimit[jm.idx_q]), float(model.upperPositionLimit[jm.idx_q])
        if value is None:
            value = 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)
        value = _lock_value(name, value, urdf)
        if lo < hi and not lo <= value <= hi:  # an empty URDF range (lower >= upper) is a placeholder: no range
            raise RobotModelError(
                f"{urdf}: cannot lock joint {name!r} at {value:g}: outside its range [{lo:g}, {hi:g}]; "
                "give a position inside it"
            )
        out[name] = value
    return out


def _lock_value(name: str, value: Any, urdf: Path, what: str = "number") -> float:
    """A lock position as a finite float, or one line naming the joint (and ``what`` to give)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or isinstance(value, bool):
        raise RobotModelError(f"{urdf}: cannot lock joint {name!r} at {value!r}: give a finite {what}")
    return v


def _requested_locks(
    report: UrdfReport, locked_joints: Any, unlocked: Any, also_locked: Any, chain: str | None
) -> tuple[Any, tuple[str, ...], list[str], list[str]]:
    """(the joints to lock, those locked by default, the chain's joints, every moving joint) from
    :meth:`RobotModel.from_urdf`'s arguments: names, comma lists and patterns expanded, the chain's
    locks added, ``unlocked`` taken out and ``also_locked`` added."""
    urdf = report.path
    moving = [j for j, t in report.joint_types.items() if t != "fixed"]
    also_locked = _expand_names(also_locked, moving, "--lock", urdf)
    unlocked = _check_unlocked(_expand_names(unlocked, moving, "--unlock", urdf), moving, report, urdf)
    if locked_joints is not None and not isinstance(locked_joints, Mapping):
        locked_joints = _expand_names(locked_joints, moving, "locked_joints", urdf)
    path = chain_joints(urdf, chain) if chain else []
    if chain:
        locked_joints = _with_chain(locked_joints, path, moving, report)
    auto: tuple[str, ...] = ()
    if locked_joints is None:
        # an unlocked leader frees its mimic joints with it
        free = set(unlocked) | {m for m, (leader, _, _) in report.mimic.items() if leader in set(unlocked)}
        auto = tuple(j for j in report.grippers if j not in free)
        locked_joints = auto
    elif unlocked and isinstance(locked_joints, Mapping):  # a table keeps the positions of the others
        locked_joints = {j: v for j, v in locked_joints.items() if j not in set(unlocked)}
    elif unlocked:
        locked_joints = [j for j in locked_joints if j not in set(unlocked)]
    if also_locked:
        if isinstance(locked_joints, Mapping):
            extra: dict[str, Any] = {j: None for j in also_locked if j not in locked_joints}  # None: default pose
            locked_joints = {**locked_joints, **extra}
        else:
            locked_joints = [*locked_joints, *(j for j in also_locked if j not in locked_joints)]
    return locked_joints, auto, path, moving


def edited_locks(robot: RobotModel, locked_joints: Any, lock: Sequence[str] = (), unlock: Sequence[str] = ()) -> Any:
    """``locked_joints`` (names, patterns, or a table name -> position) of ``robot``'s URDF with
    ``lock`` added and ``unlock`` taken out (names, comma lists, glob patterns; what ``--lock`` and
    ``--unlock`` do on a configuration's locks). A table keeps its positions; an added joint locks at
    its nominal pose.

    Raises:
        RobotModelError: A name or pattern matches no moving joint, or an unlocked joint is a
            mimic follower (one line naming the joints that exist).
    """
    if robot.report is None:
        raise RobotModelError(f"{robot.source}: no URDF report to edit its locks with; set locked_joints instead")
    locks, _, _, _ = _requested_locks(robot.report, locked_joints, tuple(unlock), tuple(lock), None)
    return dict(locks) if isinstance(locks, Mapping) else tuple(locks)


# ------------------------------------------------------------ chains and names
def chain_joints(urdf: str | os.PathLike[str], chain: str) -> list[str]:
    """The moving joints on the kinematic path of ``chain`` (``"TIP_LINK"`` or
    ``"BASE_LINK:TIP_LINK"``; the base defaults to the root link), from the base out to the tip.

    Raises:
        RobotModelError: A malformed chain, an unknown link (naming the closest link names), a
            base that is not on the path from the root to the tip, or no moving joint between them.
    """
    import difflib
    import xml.etree.ElementTree as ET

    parts = chain.split(":") if isinstance(chain, str) else []
    if not 1 <= len(parts) <= 2 or not all(p.strip() for p in parts):
        raise RobotModelError(f"chain {chain!r}: expected TIP_LINK or BASE_LINK:TIP_LINK (link names of the URDF)")
    xml = ET.parse(urdf).getroot()
    links = [lk.get("name", "") for lk in xml.findall("link")]
    parent: dict[str, tuple[str, str, str]] = {}  # child link -> (joint, parent link, type)
    for j in xml.findall("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            parent[c.get("link", "")] = (j.get("name", ""), p.get("link", ""), j.get("type", ""))
    for name in (p.strip() for p in parts):
        if name not in links:
            close = difflib.get_close_matches(name, links, n=4, cutoff=0.3) or links[:4]
            raise RobotModelError(
                f"{urdf}: chain {chain!r}: no link {name!r}; the closest link names: {', '.join(close)} "
                f"({len(links)} links in all)"
            )
    tip = parts[-1].strip()
    path = [tip]  # links from the tip up to the root
    while path[-1] in parent and len(path) <= len(links):
        path.append(parent[path[-1]][1])
    base = parts[0].strip() if len(parts) == 2 else path[-1]
    if base not in path:
        raise RobotModelError(
            f"{urdf}: chain {chain!r}: link {base!r} is not on the path from the root {path[-1]!r} to {tip!r}; "
            f"give a base among {_shortened(path[::-1])}"
        )
    kept = [parent[lk][0] for lk in path[: path.index(base)] if parent[lk][2] != "fixed"][::-1]
    if not kept:
        raise RobotModelError(f"{urdf}: chain {chain!r}: no moving joint between {base!r} and {tip!r}")
    return kept


def _with_chain(locked_joints: Any, kept: Sequence[str], moving: Sequence[str], report: UrdfReport) -> Any:
    """``locked_joints`` (None, names or name -> position) with every moving joint off the chain
    added (mimic joints are held by their leaders, or follow a free one)."""
    off = [j for j in moving if j not in kept and j not in report.mimic]
    if isinstance(locked_joints, Mapping):
        return {**locked_joints, **{j: None for j in off if j not in locked_joints}}
    have = list(locked_joints or ())
    return [*have, *(j for j in off if j not in have)]


def _chain_summary(chain: str, moving: Sequence[str], locked: Mapping[str, float], free_mimic: Mapping) -> str:
    """One line: the chain, the joints it kept (``moving`` in order, the chain's first) and those
    locked (counts and names, shortened)."""
    kept = [j for j in moving if j not in locked and j not in free_mimic]
    off = [j for j in moving if j in locked]
    said = f"chain {chain}: kept {len(kept)} joint{'s' * (len(kept) != 1)} ({_shortened(kept)}); locked {len(off)}"
    return said + (f" ({_shortened(off)})" if off else "")


def _shortened(names: Sequence[str], most: int = 6) -> str:
    """Names joined by commas, the middle ones left out past ``most``."""
    if len(names) <= most:
        return ", ".join(names)
    return f"{', '.join(names[: most - 2])}, ... {len(names) - most + 1} more ..., {names[-1]}"


def _expand_names(names: Any, known: Sequence[str], what: str, urdf: Path) -> list[str]:
    """Joint names from names, comma lists and glob patterns (``"l_*,head_?"``), in order, once each.

    Raises:
        RobotModelError: A pattern that matches no joint (naming it).
    """
    import fnmatch

    items = [names] if isinstance(names, str) else list(names or ())
    out: list[str] = []
    for item in items:
        for part in (p.strip() for p in str(item).split(",")):
            if not part:
                continue
            if any(ch in part for ch in "*?["):
                hits = fnmatch.filter(known, part)
                if not hits:
                    raise RobotModelError(
                        f"{urdf}: {what} {part!r} matches no joint (joints: {_shortened(list(known), 12)})"
                    )
            else:
                hits = [part]
            out.extend(h for h in hits if h not in out)
    return out


def _check_unlocked(unlocked: list[str], known: Sequence[str], report: UrdfReport, urdf: Path) -> list[str]:
    """``unlocked`` if every name is a moving joint and no mimic joint is unlocked without its leader;
    else one line naming the joints that exist (the closest names first) or the leader to unlock."""
    import difflib

    for name in unlocked:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=4, cutoff=0.5)
            raise RobotModelError(
                f"{urdf}: cannot unlock joint {name!r}: no such joint (joints: {_shortened(list(known), 40)})"
                + (f"; closest: {', '.join(close)}" if close else "")
            )
        if name in report.mimic and report.mimic[name][0] not in unlocked:
            leader = report.mimic[name][0]
            raise RobotModelError(
                f"{urdf}: cannot unlock joint {name!r}: it mimics {leader!r}; unlock the leader "
                f"(--unlock {leader}), which frees both"
            )
    return unlocked


def _refuse_massless(report: UrdfReport, locked: Mapping[str, float], urdf: Path) -> None:
    """Refuse, in one line, the free joints that move no mass: a URDF without any inertia said once
    (a kinematic-only description), else every such joint named with the lock that frees the run."""
    free = [name for name in report.massless if name not in locked]
    if not free:
        return
    if report.inertial_links == 0:
        raise RobotModelError(
            f"{urdf}: {report.no_inertia_line()}; nlinkbln simulates dynamics: give the links <inertial> "
            "(mass, centre of mass, inertia)"
        )
    these = f"joint {free[0]!r} moves" if len(free) == 1 else f"joints {_shortened(free, 10)} move"
    raise RobotModelError(
        f"{urdf}: {these} no mass (the links after {'it' if len(free) == 1 else 'them'} have zero mass and inertia), "
        f"so nothing can be controlled there; lock {'it' if len(free) == 1 else 'them'} (--lock {','.join(free)}) "
        "or give their links <inertial>"
    )


#: M scaled to a unit diagonal (D^-1/2 M D^-1/2) with an eigenvalue below this is singular there
#: (the iCubs whose head has no inertia: 4e-7 at the design's start pose; every other robot of
#: the collections of issue 33: 1.6e-3 and more).
SINGULAR_RATIO = 1e-5


def singular_motion(robot: RobotModel, q: Any) -> tuple[list[str], list[str]]:
    """The motions of ``robot`` at ``q`` that move no inertia: (the joints they move, a smallest set
    of joints whose locking leaves M(q) regular); ([], []) when M(q) is regular.

    A joint with M_ii = 0 is such a motion alone; otherwise the null space of M scaled to a unit
    diagonal (eigenvalues below :data:`SINGULAR_RATIO`), e.g. two neck joints turning a head of
    zero inertia about its centre of mass. Locking the joints that pivot a QR of the null basis
    removes it: no null vector is left among the free joints.
    """
    M = robot.mass_matrix(np.asarray(q, dtype=float))
    d = np.diag(M).copy()
    zero = d <= 1e-12 * max(float(d.max()), 1e-300)
    s = 1.0 / np.sqrt(np.where(zero, 1.0, d))
    Ms = M * s[:, None] * s[None, :]
    Ms[zero, :], Ms[:, zero] = 0.0, 0.0
    w, V = np.linalg.eigh(0.5 * (Ms + Ms.T))
    N = V[:, w <= SINGULAR_RATIO] * s[:, None]
    if not N.shape[1]:
        return [], []
    N = N / np.abs(N).max(axis=0)
    moved = [robot.joint_names[i] for i in np.flatnonzero(np.abs(N).max(axis=1) > 0.05)]
    B, lock = N.copy(), []
    for _ in range(N.shape[1]):
        i = int(np.argmax(np.linalg.norm(B, axis=1)))
        lock.append(robot.joint_names[i])
        r = B[i] / np.linalg.norm(B[i])
        B = B - np.outer(B @ r, r)
    return moved, lock


def singular_motion_advice(robot: RobotModel, q: Any, where: str = "the start pose") -> str:
    """One line naming the joints whose motion moves no inertia at ``q`` and the ``--lock`` (or
    ``--chain``) that removes it; "" when M(q) is regular (:func:`singular_motion`)."""
    moved, lock = singular_motion(robot, q)
    if not moved:
        return ""
    M = robot.mass_matrix(np.asarray(q, dtype=float))
    if len(moved) == 1:
        i = robot.joint_names.index(moved[0])
        what = (
            f"joint {moved[0]!r} moves no inertia (M_ii = {M[i, i]:.3g}: its links' mass lies on its axis and "
            "they have no rotational inertia)"
        )
    else:
        what = (
            f"moving joints {_shortened(moved, 8)} together moves no inertia (a null direction of M: the links "
            "they carry have no inertia along it)"
        )
    return (
        f"{robot.urdf_path}: the mass matrix is singular at {where}: {what}, so "
        f"no torque sets that motion and every run stops at t = 0; lock {', '.join(lock)} (--lock {','.join(lock)}), "
        "or keep one arm with --chain TIP_LINK"
    )
