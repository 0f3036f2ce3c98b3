"""MuJoCo as a second plant: the same URDF, dynamics only, driven like :class:`~nlinkbln.plant.Plant`.

Install with ``pip install "nlinkbln[mujoco]"``. :func:`mujoco_urdf` rewrites the robot's URDF
for MuJoCo's importer and says what it changed:

* visuals and collisions are removed (MuJoCo would load their meshes; the dynamics does not
  need them), and the model has no contacts;
* a link whose inertia is not positive definite (the paper arm's point masses) gets the
  inertia of a solid sphere of radius 1 mm about its centre of mass, 0.4 m r^2 = 4e-7 kg m^2
  per kg on each axis, which MuJoCo requires; it changes the paper arm's mass matrix by at
  most 4e-7 kg m^2 (relative 3e-7: :func:`compare_dynamics` reports it);
* revolute joints become continuous (hinges without limits: Pinocchio's plant has none), joints
  the robot locks (grippers) become fixed; MuJoCo's joint limits, friction and armature are
  switched off after loading, and its damping is set to the plant's.

:class:`MujocoPlant` integrates with MuJoCo's RK4. Over each period the generalized force
sat(D(tau)) - f_dis(t + dt/2) is held (the torque is held by the loop anyway); the viscous
damping -d q' is MuJoCo's own ``dof_damping``, integrated inside its steps.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np

from .exceptions import ConfigurationError
from .plant import Plant

__all__ = ["DynamicsAgreement", "MujocoPlant", "compare_dynamics", "mujoco_urdf"]

#: The radius [m] of the sphere whose inertia a link without one gets.
POINT_MASS_RADIUS = 1e-3


class MujocoWarning(UserWarning):
    """A warning MuJoCo raised (its own handler would write MUJOCO_LOG.TXT into the working folder)."""


def _to_python_warning(message: str) -> None:
    warnings.warn(f"MuJoCo: {' '.join(str(message).split())}", MujocoWarning, stacklevel=2)


def _mujoco() -> Any:
    try:
        import mujoco
    except ImportError:
        raise ConfigurationError(
            'MuJoCo is not installed; pip install "nlinkbln[mujoco]" (or pip install mujoco)'
        ) from None
    # MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the user's working folder:
    # its warnings become Python warnings instead
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_to_python_warning)
    return mujoco


def mujoco_urdf(robot: Any) -> tuple[str, list[str]]:
    """The robot's URDF for MuJoCo's importer, dynamics only, and the list of what was changed.

    Raises:
        ConfigurationError: A joint locked at a value other than 0 (MuJoCo gets it as fixed at 0).
    """
    tree = ET.parse(robot.urdf_path)
    root = tree.getroot()
    changes: list[str] = []
    dropped = 0
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
                dropped += 1
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass = float(inertial.find("mass").get("value", "0")) if inertial.find("mass") is not None else 0.0
        it = inertial.find("inertia")
        if it is None or mass <= 0:
            continue
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        v = {k: float(it.get(k, "0")) for k in keys}
        inertia = np.array(
            [[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]], [v["ixz"], v["iyz"], v["izz"]]]
        )
        floor = 0.4 * mass * POINT_MASS_RADIUS**2
        if np.linalg.eigvalsh(inertia).min() < floor:
            for k in ("ixx", "iyy", "izz"):
                it.set(k, repr(v[k] + floor))
            changes.append(
                f"link {link.get('name')!r}: inertia not positive definite; added {floor:.3g} kg m^2 on each axis "
                f"(a {1e3 * POINT_MASS_RADIUS:g} mm sphere of {mass:g} kg)"
            )
    if dropped:
        changes.append(f"removed {dropped} visual/collision elements (dynamics only)")
    limited = 0
    for joint in root.findall("joint"):
        name = joint.get("name")
        if joint.get("type") == "revolute":  # a hinge without limits (Pinocchio's plant has none)
            joint.set("type", "continuous")
            limited += 1
        if name in robot.locked_joints:
            if robot.locked_joints[name] != 0.0:
                raise ConfigurationError(
                    f"joint {name!r} is locked at {robot.locked_joints[name]:g}; the MuJoCo plant fixes locked joints "
                    "at 0 only: lock it at 0 or unlock it"
                )
            joint.set("type", "fixed")
            changes.append(f"joint {name!r} locked: fixed")
    if limited:
        changes.append(f"{limited} revolute joints made continuous (no position limits, as in Pinocchio's plant)")
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", {"discardvisual": "true", "fusestatic": "false", "strippath": "true"})
    return ET.tostring(root, encoding="unicode"), changes


class MujocoPlant:
    """A :class:`~nlinkbln.plant.Plant`'s robot in MuJoCo, with the plant's deadzone, saturation,
    disturbance and damping (see the module docstring).

    Args:
        plant: The Pinocchio plant it mirrors (its robot's URDF, deadzone, limits, f_dis).

    Attributes:
        model, data: MuJoCo's ``MjModel`` and ``MjData``.
        changes: What :func:`mujoco_urdf` changed in the URDF.
    """

    def __init__(self, plant: Plant) -> None:
        mujoco = _mujoco()
        if not isinstance(plant, Plant):
            raise ConfigurationError(f"MujocoPlant needs a Plant, got {type(plant).__name__}")
        if plant.model_error:
            raise ConfigurationError("the MuJoCo plant loads the URDF as is: use model_error = 0")
        if plant.robot.mimic_joints:
            raise ConfigurationError(
                f"{plant.robot.source} has mimic joints ({', '.join(plant.robot.mimic_joints)}); the MuJoCo plant "
                "imports joints one by one, so use the Pinocchio plant or lock the group's leader (--lock)"
            )
        self.plant = plant
        robot = plant.robot
        text, self.changes = mujoco_urdf(robot)
        try:
            self.model = mujoco.MjModel.from_xml_string(text)
        except ValueError as exc:
            raise ConfigurationError(f"MuJoCo refused {robot.urdf_path}: {exc}") from None
        m = self.model
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        m.jnt_limited[:] = 0
        m.dof_damping[:] = 0.0
        m.dof_frictionloss[:] = 0.0
        m.dof_armature[:] = 0.0
        self.data = mujoco.MjData(m)
        self._mj = mujoco
        n = robot.n
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
        if m.nv != n:
            raise ConfigurationError(
                f"MuJoCo built {m.nv} degrees of freedom from {robot.urdf_path}, the robot has {n} "
                f"({', '.join(robot.joint_names)}); MuJoCo's joints: {', '.join(str(x) for x in names)}"
            )
        ids = []
        for name in robot.joint_names:
            if name not in names:
                raise ConfigurationError(f"MuJoCo has no joint {name!r}; its joints: {', '.join(map(str, names))}")
            ids.append(names.index(name))
        self.qpos_index = np.array([m.jnt_qposadr[j] for j in ids])
        self.dof_index = np.array([m.jnt_dofadr[j] for j in ids])
        m.dof_damping[self.dof_index] = plant.damping_vector
        self._M = np.zeros((m.nv, m.nv))

    # ------------------------------------------------------------------ state
    def reset(self, q: Any, dq: Any) -> None:
        """Set the joint state (our joint order) and time 0."""
        d = self.data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self.qpos_index] = np.asarray(q, dtype=float)
        d.qvel[self.dof_index] = np.asarray(dq, dtype=float)
        d.time = 0.0
        self._mj.mj_forward(self.model, d)

    @property
    def q(self) -> np.ndarray:
        """Joint positions (n,), our joint order."""
        return self.data.qpos[self.qpos_index].copy()

    @property
    def dq(self) -> np.ndarray:
        """Joint velocities (n,)."""
        return self.data.qvel[self.dof_index].copy()

    def step(self, t: float, tau: Any, dt: float, *, substeps: int = 1) -> None:
        """Hold the command tau over [t, t + dt]: sat(D(tau)) - f_dis(t + dt/2) as the applied force,
        ``substeps`` MuJoCo RK4 steps of dt / substeps."""
        d = self.data
        force = self.plant.generalized_force(t + 0.5 * dt, np.zeros(self.plant.n), tau)  # damping: MuJoCo's
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[self.dof_index] = force
        self.model.opt.timestep = dt / substeps
        for _ in range(substeps):
            self._mj.mj_step(self.model, d)

    # --------------------------------------------------------------- dynamics
    def dynamics(self, q: Any, dq: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, C q' + G, G) at (q, q') from MuJoCo, our joint order."""
        mj, m, d = self._mj, self.model, self.data
        saved = d.qpos.copy(), d.qvel.copy()
        idx = self.dof_index
        self.reset(q, np.zeros(len(idx)))
        grav = d.qfrc_bias[idx].copy()
        self.reset(q, dq)
        mj.mj_fullM(m, d, self._M)
        M = self._M[np.ix_(idx, idx)].copy()
        bias = d.qfrc_bias[idx].copy()
        d.qpos[:], d.qvel[:] = saved
        mj.mj_forward(m, d)
        return M, bias, grav


@dataclass
class DynamicsAgreement:
    """Largest differences between MuJoCo's and Pinocchio's dynamics over random states.

    Attributes:
        samples: States compared.
        mass_matrix: max |M_mj - M_pin| / max |M_pin|.
        gravity: max |G_mj - G_pin| / max |G_pin|.
        bias: max |(C q' + G)_mj - (C q' + G)_pin| / max |(C q' + G)_pin|.
    """

    samples: int
    mass_matrix: float
    gravity: float
    bias: float

    def __str__(self) -> str:
        return (
            f"{self.samples} random states: max relative difference M {self.mass_matrix:.1e}, "
            f"gravity {self.gravity:.1e}, bias C q' + G {self.bias:.1e}"
        )


def compare_dynamics(mj: MujocoPlant, *, samples: int = 20, seed: int = 0) -> DynamicsAgreement:
    """M, gravity and bias forces of MuJoCo against Pinocchio at ``samples`` random states
    (q uniform within the joint limits, or [-pi, pi]; q' uniform in [-2, 2])."""
    robot = mj.plant.robot
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower_limits), robot.lower_limits, -math.pi)
    hi = np.where(np.isfinite(robot.upper_limits), robot.upper_limits, math.pi)
    err = {"M": 0.0, "G": 0.0, "b": 0.0}
    scale = {"M": 0.0, "G": 0.0, "b": 0.0}
    for _ in range(samples):
        q, dq = rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, robot.n)
        M, bias, grav = mj.dynamics(q, dq)
        Mp, Gp = robot.mass_matrix(q), robot.gravity(q)
        bp = robot.coriolis_matrix(q, dq) @ dq + Gp
        for key, a, b in (("M", M, Mp), ("G", grav, Gp), ("b", bias, bp)):
            err[key] = max(err[key], float(np.abs(a - b).max()))
            scale[key] = max(scale[key], float(np.abs(b).max()))
    rel = {k: err[k] / scale[k] if scale[k] > 0 else err[k] for k in err}
    return DynamicsAgreement(samples, rel["M"], rel["G"], rel["b"])
