"""The URDF front-end: one yourdfpy parse (no meshes loaded) before Pinocchio builds the model.

:func:`inspect_urdf` reads a URDF once and reports what Pinocchio does not say: joints
without ``<limit>``, mimic joints (leader, multiplier, offset), gripper and finger joints,
moving subtrees with zero mass, effort limits that look like placeholders, and every mesh
file with whether it resolves (relative paths and ``package://``). :func:`load_robot
<nlinkbln.robot.load_robot>` acts on the report (refusing what it cannot simulate, one line
each), ``nlinkbln info`` prints it, and the recorder falls back to a skeleton drawn from the
model when meshes are missing.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .exceptions import RobotModelError

__all__ = ["GRIPPER_WORDS", "MeshRef", "UrdfReport", "inspect_urdf", "resolve_mesh"]

#: Joint names that mark a gripper or a hand's finger (matched case-insensitively).
GRIPPER_WORDS = ("finger", "gripper")
#: An effort above this multiple of the static torque the joint's subtree can need is a placeholder.
PLACEHOLDER_RATIO = 1000.0
_MOVING = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class MeshRef:
    """One visual mesh of a link: the file as written, and where it was found (None: missing)."""

    link: str
    filename: str
    resolved: Path | None


@dataclass
class UrdfReport:
    """What one parse of a URDF found (see the module docstring).

    Attributes:
        path: The URDF file.
        joint_types: Joint name -> URDF type, in file order.
        no_limit: Revolute and prismatic joints without ``<limit>``.
        mimic: Mimic joints: name -> (leader, multiplier, offset).
        grippers: Gripper or finger joints: by name, or a mimic pair at the end of a chain.
        massless: Moving joints whose subtree has zero mass and inertia.
        placeholder_efforts: Joint -> effort that is 0, missing, or over 1000 times the static
            torque its subtree can need.
        meshes: Every visual mesh.
        colours: Link -> RGBA of its first visual's material, where given.
    """

    path: Path
    joint_types: dict[str, str] = field(default_factory=dict)
    no_limit: list[str] = field(default_factory=list)
    mimic: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    grippers: list[str] = field(default_factory=list)
    massless: list[str] = field(default_factory=list)
    placeholder_efforts: dict[str, float] = field(default_factory=dict)
    meshes: list[MeshRef] = field(default_factory=list)
    colours: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)

    @property
    def missing_meshes(self) -> list[MeshRef]:
        """The meshes that do not resolve to a file."""
        return [m for m in self.meshes if m.resolved is None]

    def warnings(self) -> list[str]:
        """One line per finding worth a user's attention."""
        out = []
        for name, (leader, mult, off) in self.mimic.items():
            out.append(f"joint {name!r} mimics {leader!r} (q = {mult:g} q_{leader} + {off:g})")
        for name in self.massless:
            out.append(f"joint {name!r} moves no mass (its links have zero mass and inertia)")
        for name, e in self.placeholder_efforts.items():
            out.append(f"joint {name!r} has effort {e:g}: " + ("no limit" if e <= 0 else "looks like a placeholder"))
        missing = self.missing_meshes
        if missing:
            links = sorted({m.link for m in missing})
            out.append(
                f"{len(missing)} of {len(self.meshes)} meshes are missing (links {', '.join(links)}; first: "
                f"{missing[0].filename}); recordings draw a skeleton instead"
            )
        return out

    def lines(self) -> list[str]:
        """The summary ``nlinkbln info`` prints under the joint table."""
        found = len(self.meshes) - len(self.missing_meshes)
        out = [
            f"mimic joints: {', '.join(f'{k} <- {v[0]}' for k, v in self.mimic.items()) or 'none'}",
            f"gripper/finger joints: {', '.join(self.grippers) or 'none'}",
            f"meshes found: {found} of {len(self.meshes)}",
        ]
        return out + [f"warning: {w}" for w in self.warnings()]


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: Sequence[str | Path] = ()) -> Path | None:
    """The file a URDF mesh reference names, or None when it is not there.

    ``package://pkg/rest`` is looked up as ``DIR/pkg/rest`` and ``DIR/rest`` in each package
    folder, ``file://`` and absolute paths as they are, anything else relative to the URDF.
    """
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        pkg, _, tail = rest.partition("/")
        for d in package_dirs:
            for cand in (Path(d) / pkg / tail, Path(d) / tail):
                if cand.is_file():
                    return cand
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    p = Path(filename)
    p = p if p.is_absolute() else urdf_dir / p
    return p if p.is_file() else None


def inspect_urdf(path: str | Path, package_dirs: Sequence[str | Path] = ()) -> UrdfReport:
    """Parse a URDF once with yourdfpy (meshes not loaded) and report on it.

    Raises:
        RobotModelError: The file is not a readable URDF (one line, naming it).
    """
    import yourdfpy

    urdf = Path(path)
    logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)  # it logs errors it recovers from
    try:
        u = yourdfpy.URDF.load(
            str(urdf),
            build_scene_graph=False,
            load_meshes=False,
            load_collision_meshes=False,
            build_collision_scene_graph=False,
        )
    except Exception as exc:  # lxml and yourdfpy raise many kinds
        raise RobotModelError(
            f"{urdf}: not a readable URDF ({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from None
    robot = u.robot
    rep = UrdfReport(path=urdf)
    children: dict[str, list] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j)
        rep.joint_types[j.name] = j.type
        if j.type in ("revolute", "prismatic") and j.limit is None:
            rep.no_limit.append(j.name)
        if j.mimic is not None and j.type != "fixed":
            rep.mimic[j.name] = (j.mimic.joint, float(j.mimic.multiplier or 1.0), float(j.mimic.offset or 0.0))
    links = {link.name: link for link in robot.links}

    def subtree(link: str) -> list[str]:
        out, stack = [], [link]
        while stack:
            name = stack.pop()
            out.append(name)
            stack.extend(j.child for j in children.get(name, []))
        return out

    def mass_of(names: list[str]) -> tuple[float, float]:
        m = inertia = 0.0
        for name in names:
            inl = links[name].inertial if name in links else None
            if inl is not None:
                m += float(inl.mass or 0.0)
                if inl.inertia is not None:
                    inertia += float(abs(inl.inertia).sum())
        return m, inertia

    moving = [j for j in robot.joints if j.type in _MOVING]
    for j in moving:
        sub = subtree(j.child)
        mass, inertia = mass_of(sub)
        if mass <= 0.0 and inertia <= 0.0:
            rep.massless.append(j.name)
        effort = float(j.limit.effort) if (j.limit is not None and j.limit.effort is not None) else 0.0
        reach = 0.05 + _reach(j.child, children)
        static = mass * 9.81 * (reach if j.type != "prismatic" else 1.0)
        if effort <= 0.0 or (static > 0 and effort > PLACEHOLDER_RATIO * static):
            rep.placeholder_efforts[j.name] = effort
    names = [j.name for j in moving]
    by_name = [n for n in names if any(w in n.lower() for w in GRIPPER_WORDS)]
    leaders = {v[0] for v in rep.mimic.values()}
    end_pairs = [
        j.name
        for j in moving
        if (j.name in rep.mimic or j.name in leaders)
        and all(
            c.type == "fixed" or c.name in rep.mimic or c.name in leaders for c in _descendant_joints(j.child, children)
        )
    ]
    grip = list(dict.fromkeys(by_name + end_pairs))
    rep.grippers = [] if len(grip) == len(names) else grip  # a robot that is one finger keeps it
    named = {
        m.name: m.color.rgba
        for m in getattr(robot, "materials", []) or []
        if m.name and m.color is not None and m.color.rgba is not None
    }
    for link in robot.links:
        for v in link.visuals:
            if v.geometry is not None and v.geometry.mesh is not None:
                fn = v.geometry.mesh.filename
                rep.meshes.append(MeshRef(link.name, fn, resolve_mesh(fn, urdf.parent, package_dirs)))
        for v in link.visuals:
            mat = v.material
            rgba = None
            if mat is not None and mat.color is not None and mat.color.rgba is not None:
                rgba = mat.color.rgba
            elif mat is not None and mat.name in named:  # a material declared once at the top
                rgba = named[mat.name]
            if rgba is not None:
                rep.colours[link.name] = tuple(float(x) for x in rgba)  # type: ignore[assignment]
                break
    return rep


def _descendant_joints(link: str, children: dict[str, list]) -> list:
    out, stack = [], [link]
    while stack:
        for j in children.get(stack.pop(), []):
            out.append(j)
            stack.append(j.child)
    return out


def _reach(link: str, children: dict[str, list]) -> float:
    """The longest chain of joint offsets below a link [m]: the lever its subtree can have."""
    best = 0.0
    for j in children.get(link, []):
        off = 0.0 if j.origin is None else math.sqrt(float((j.origin[:3, 3] ** 2).sum()))
        best = max(best, off + _reach(j.child, children))
    return best
