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
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .exceptions import RobotModelError

__all__ = [
    "GRIPPER_WORDS",
    "MAX_JOINTS",
    "MeshRef",
    "UrdfReport",
    "check_mimic",
    "check_tree",
    "check_urdf",
    "find_hands",
    "find_package",
    "inspect_urdf",
    "lock_arguments",
    "package_reference",
    "reduced_model",
    "resolve_mesh",
]

#: Joint names that mark a gripper or a hand's finger (matched case-insensitively).
GRIPPER_WORDS = ("finger", "gripper")
#: An effort above this multiple of the static torque the joint's subtree can need is a placeholder.
PLACEHOLDER_RATIO = 1000.0
#: A hand (:func:`find_hands`): a link from which at least this many fingers branch ...
HAND_FINGERS = 3
#: ... each a serial chain of at most this many moving joints ...
FINGER_JOINTS = 8
#: ... reaching at most this far from its first joint [m] ...
FINGER_REACH = 0.2
#: ... below at least this many moving joints (the arm it is locked for by default).
HAND_ARM_JOINTS = 3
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
        grippers: Gripper or finger joints: by name, a mimic pair at the end of a chain, or a hand's
            (:attr:`hands`).
        hands: Hands found by structure (:func:`find_hands`): the link the fingers branch from ->
            the moving joints of its subtree.
        massless: Moving joints whose subtree has zero mass and inertia.
        inertial_links: Links with a mass or an inertia > 0 (0: a kinematic-only URDF).
        placeholder_efforts: Joint -> effort that is 0, missing, or over 1000 times the static
            torque its subtree can need.
        meshes: Every visual mesh.
        colours: Link -> RGBA of its first visual's material, where given.
        root: The root link (bolted to the world).
    """

    path: Path
    joint_types: dict[str, str] = field(default_factory=dict)
    no_limit: list[str] = field(default_factory=list)
    mimic: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    grippers: list[str] = field(default_factory=list)
    hands: dict[str, list[str]] = field(default_factory=dict)
    massless: list[str] = field(default_factory=list)
    inertial_links: int = -1
    placeholder_efforts: dict[str, float] = field(default_factory=dict)
    meshes: list[MeshRef] = field(default_factory=list)
    colours: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    root: str = ""

    @property
    def missing_meshes(self) -> list[MeshRef]:
        """The meshes that do not resolve to a file."""
        return [m for m in self.meshes if m.resolved is None]

    def warnings(self, skip: set[str] | frozenset[str] = frozenset()) -> list[str]:
        """One line per finding worth a user's attention (none about the joints in ``skip``: locked)."""
        out = []
        for name, (leader, mult, off) in self.mimic.items():
            if name not in skip:
                out.append(f"joint {name!r} mimics {leader!r} (q = {mult:g} q_{leader} + {off:g})")
        massless = [name for name in self.massless if name not in skip]
        if self.inertial_links == 0:
            out.append(self.no_inertia_line())
        elif len(massless) == 1:
            out.append(f"joint {massless[0]!r} moves no mass (its links have zero mass and inertia)")
        elif massless:
            out.append(f"joints {_listed(massless)} move no mass (their links have zero mass and inertia)")
        shown = {k: e for k, e in self.placeholder_efforts.items() if k not in skip}
        same = {e for e in shown.values() if e > 0}
        if len(shown) > 2 and len(same) == 1 and len(shown) == sum(e > 0 for e in shown.values()):
            out.append(f"joints {', '.join(shown)} all have effort {same.pop():g}: looks like a placeholder")
        else:
            for name, e in shown.items():
                out.append(f"joint {name!r} " + ("has no effort limit (0 or missing)" if e <= 0 else
                                                 f"has effort {e:g}: looks like a placeholder"))  # fmt: skip
        missing = self.missing_meshes
        if missing:
            links = sorted({m.link for m in missing})
            out.append(
                f"{len(missing)} of {len(self.meshes)} meshes are missing (links {', '.join(links)}; first: "
                f"{missing[0].filename}); recordings draw a skeleton instead"
            )
        return out

    def no_inertia_line(self) -> str:
        """One line: the URDF has no inertias at all, so no joint moves any."""
        moving = [j for j, t in self.joint_types.items() if t in _MOVING]
        return (
            f"the URDF has no inertias (no link has an <inertial> with a mass or inertia > 0: a kinematic-only "
            f"description), so none of its {len(moving)} moving joints ({_listed(moving)}) moves any mass"
        )

    def hand_line(self, locked: Sequence[str] | set[str] = ()) -> str:
        """One line naming each hand and its joints ("" without hands); with ``locked``, only the
        hands whose joints are all in it (those locked by default)."""
        shown = {palm: js for palm, js in self.hands.items() if not locked or set(js) <= set(locked)}
        return "; ".join(f"hand at {palm!r}: {len(js)} joints ({_listed(js, 6)})" for palm, js in shown.items())

    def lines(self, skip: set[str] | frozenset[str] = frozenset()) -> list[str]:
        """The summary ``nlinkbln info`` prints under the joint table (``skip``: see :meth:`warnings`)."""
        found = len(self.meshes) - len(self.missing_meshes)
        groups: dict[str, list[str]] = {}
        for k, v in self.mimic.items():
            groups.setdefault(v[0], []).append(k)
        out = [
            "mimic groups: "
            + ("; ".join(f"{lead} leads {', '.join(ms)}" for lead, ms in groups.items()) or "none")
            + (f" (mimic joints: {', '.join(f'{k} <- {v[0]}' for k, v in self.mimic.items())})" if self.mimic else ""),
            f"gripper/finger joints: {', '.join(self.grippers) or 'none'}",
            *([f"hands (found by structure): {self.hand_line()}"] if self.hands else []),
            f"meshes found: {found} of {len(self.meshes)}",
        ]
        return out + [f"warning: {w}" for w in self.warnings(skip)]


def _listed(names: Sequence[str], most: int = 8) -> str:
    """Names joined by commas, the middle ones left out past ``most``."""
    names = list(names)
    if len(names) <= most:
        return ", ".join(names)
    return f"{', '.join(names[: most - 2])}, ... {len(names) - most + 1} more ..., {names[-1]}"


def parse_xml(urdf: Path) -> ET.Element:
    """Parse the URDF's XML; tolerate namespace prefixes that are used but never declared.

    Published URDFs carry attributes and elements such as ``drake:acceleration`` without an
    ``xmlns:drake`` declaration; urdfdom ignores them, a strict XML parser refuses the file. Such prefixes
    are declared on the root element before parsing, so the file reads as urdfdom reads it.
    """
    try:
        return ET.parse(urdf).getroot()
    except ET.ParseError as exc:
        if "unbound prefix" not in str(exc):
            raise
    import re

    text = urdf.read_text(errors="replace")
    used = re.findall(r"\s([A-Za-z_][\w.-]*):[A-Za-z_][\w.-]*\s*=", text) + re.findall(r"</?([A-Za-z_][\w.-]*):", text)
    prefixes = sorted(set(used) - {"xmlns", "xml"})
    decl = " ".join(f'xmlns:{p}="urn:nlinkbln:undeclared:{p}"' for p in prefixes)
    text = re.sub(r"<robot\b", f"<robot {decl}", text, count=1)
    return ET.fromstring(text)


def check_urdf(urdf: Path) -> ET.Element:
    """Reject malformed XML and joints nlinkbln cannot control, naming file and joint.

    The standard library's parser is strict where yourdfpy (:mod:`nlinkbln.urdf`, which reads
    the URDF's content) silently recovers from broken XML.
    """
    try:
        root = parse_xml(urdf)
    except ET.ParseError as exc:
        raise RobotModelError(f"{urdf}: malformed URDF (XML error: {exc})") from None
    except OSError as exc:
        raise RobotModelError(f"{urdf}: cannot be read ({exc.strerror})") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise RobotModelError(f"{urdf}: not a readable URDF ({_short(exc)})") from None
    if root.tag != "robot":
        raise RobotModelError(f"{urdf}: not a URDF (root element <{root.tag}>, expected <robot>)")
    for joint in root.findall("joint"):
        jtype = joint.get("type", "")
        name = joint.get("name", "?")
        if jtype in ("floating", "planar"):
            raise RobotModelError(
                f"{urdf}: joint {name!r} is {jtype} (multi-DoF); nlinkbln supports revolute, "
                "continuous and prismatic joints (fixed joints are merged)"
            )
        if jtype not in ("revolute", "continuous", "prismatic", "fixed"):
            raise RobotModelError(f"{urdf}: joint {name!r} has unsupported type {jtype!r}")
    check_tree(root, urdf)
    check_mimic(root, urdf)
    return root


def root_link(root: ET.Element) -> str:
    """The one link that is no joint's child (after :func:`check_tree`)."""
    children = {c.get("link") for j in root.findall("joint") for c in j.findall("child")}
    return next(link.get("name") or "" for link in root.findall("link") if link.get("name") not in children)


#: The most moving joints a URDF may have (Pinocchio's data for a 400-link chain takes 4.1 GB).
MAX_JOINTS = 128
#: The most links a URDF may have, fixed ones included.
MAX_LINKS = 1000
#: A link's mass above this [kg] is not a robot's (1e308 broke the design's linear algebra).
MAX_MASS = 1e6
#: An offset or a size above this [m] is not a robot's (1e308 overflows every squared length).
MAX_LENGTH = 1e4
#: A mimic multiplier beyond this in size is not a robot's (a gear ratio; 1e308 overflowed M).
MAX_MULTIPLIER = 1e3
#: The attributes each geometry needs: name -> (attribute, count of numbers).
_SHAPES = {"box": (("size", 3),), "cylinder": (("radius", 1), ("length", 1)), "sphere": (("radius", 1),),
           "capsule": (("radius", 1), ("length", 1)), "mesh": ()}  # fmt: skip


def _short(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200] or type(exc).__name__


def _count(count: int, kind: str = "") -> str:
    return f"a {kind}number" if count == 1 else f"{count} {kind}numbers"


def _floats(
    text: str | None, count: int, what: str, where: str, *, infinite: bool = False, bound: float = math.inf
) -> list[float] | None:
    """``count`` finite numbers (or infinite ones, with ``infinite``), each of size at most
    ``bound``, from an attribute, or None when it is absent."""
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split()]
    except ValueError:
        vals = []
    if len(vals) != count or not all(math.isfinite(v) or (infinite and not math.isnan(v)) for v in vals):
        # one wording for a word, a comma, a count or a NaN: what the attribute must hold
        sep = " separated by spaces, not commas" if "," in text else ""
        raise RobotModelError(f"{where}: {what} = {text[:60]!r} must be {_count(count, 'finite ')}{sep}")
    if any(math.isfinite(v) and abs(v) > bound for v in vals):
        raise RobotModelError(f"{where}: {what} = {text[:60]!r} is beyond {bound:g} in size; not a robot's")
    return vals


def check_tree(root: ET.Element, urdf: Path) -> None:
    """Check the kinematic tree before anything walks it (urdfdom, Pinocchio, yourdfpy, the
    design): one root link, every joint's parent and child a link, a child of one joint only,
    parent != child, no cycle, at most :data:`MAX_JOINTS` moving joints, non-zero finite axes,
    finite origins, limits and inertias, masses in [0, MAX_MASS], every ``<mesh>`` with a
    filename. Iterative: a 999-link chain is no deeper a recursion than a 2-link one.

    Raises:
        RobotModelError: The first defect, in one line naming the file and the element.
    """
    links = [link.get("name") for link in root.findall("link")]
    if not links:
        raise RobotModelError(f"{urdf}: no <link> at all; a URDF needs at least one link")
    if any(not name for name in links):
        raise RobotModelError(f"{urdf}: a <link> has no name")
    seen: set[str] = set()
    for name in links:
        if name in seen:
            raise RobotModelError(f"{urdf}: link {name!r} is defined twice")
        seen.add(name)
    if len(links) > MAX_LINKS:
        raise RobotModelError(f"{urdf}: {len(links)} links; nlinkbln takes at most {MAX_LINKS}")
    parent_of: dict[str, str] = {}
    children: dict[str, list[str]] = {}
    names: set[str] = set()
    moving = 0
    for joint in root.findall("joint"):
        name = joint.get("name") or "?"
        where = f"{urdf}: joint {name!r}"
        if name in names:
            raise RobotModelError(f"{where} is defined twice")
        names.add(name)
        p, c = joint.find("parent"), joint.find("child")
        parent = p.get("link") if p is not None else None
        child = c.get("link") if c is not None else None
        if not parent or not child:
            raise RobotModelError(f"{where} needs <parent link=...> and <child link=...>")
        for role, link in (("parent", parent), ("child", child)):
            if link not in seen:
                raise RobotModelError(f"{where}: its {role} link {link!r} is not defined")
        if parent == child:
            raise RobotModelError(f"{where}: link {parent!r} is its own parent")
        if child in parent_of:
            raise RobotModelError(
                f"{where}: link {child!r} is already the child of another joint (a URDF is a tree: one parent per link)"
            )
        parent_of[child] = parent
        children.setdefault(parent, []).append(child)
        moving += _check_joint_numbers(joint, where)
    if moving > MAX_JOINTS:
        raise RobotModelError(
            f"{urdf}: {moving} moving joints; nlinkbln takes at most {MAX_JOINTS} (Pinocchio's data grows as n^3)"
        )
    _check_one_tree(links, parent_of, children, urdf)
    for link in root.findall("link"):
        _check_link_numbers(link, f"{urdf}: link {link.get('name')!r}")


def _check_joint_numbers(joint: ET.Element, where: str) -> int:
    """A joint's axis (moving joints: finite, non-zero), origin and limits (finite, effort and
    velocity >= 0); 1 for a moving joint, else 0."""
    moving = 0
    if joint.get("type", "") in _MOVING:
        moving = 1
        axis = joint.find("axis")
        xyz = _floats(axis.get("xyz") if axis is not None else None, 3, "axis xyz", where)
        if xyz is not None and math.sqrt(sum(v * v for v in xyz)) < 1e-9:
            raise RobotModelError(f"{where}: axis xyz = {axis.get('xyz')!r} is zero; give a direction")  # type: ignore[union-attr]
    origin = joint.find("origin")
    if origin is not None:
        _floats(origin.get("xyz"), 3, "origin xyz", where, bound=MAX_LENGTH)
        _floats(origin.get("rpy"), 3, "origin rpy", where, bound=MAX_LENGTH)
    limit = joint.find("limit")
    if limit is not None:
        for key in ("lower", "upper", "effort", "velocity"):
            v = _floats(limit.get(key), 1, f"limit {key}", where, infinite=True)
            if v is not None and key in ("effort", "velocity") and v[0] < 0:
                raise RobotModelError(f"{where}: limit {key} = {v[0]:g} is negative; give a value >= 0")
    return moving


def _check_one_tree(links: list[str], parent_of: dict[str, str], children: dict[str, list[str]], urdf: Path) -> None:
    """One root link, and every link reached from it (no loop of joints); iterative."""
    roots = [name for name in links if name not in parent_of]
    if len(roots) != 1:
        if not roots:
            raise RobotModelError(f"{urdf}: every link has a parent, so the joints form a loop; a URDF is a tree")
        raise RobotModelError(
            f"{urdf}: {len(roots)} root links ({', '.join(roots[:4])}{', ...' if len(roots) > 4 else ''}); "
            "a URDF is one tree: connect them with joints"
        )
    reached, stack = {roots[0]}, [roots[0]]
    while stack:
        for c in children.get(stack.pop(), ()):
            if c not in reached:
                reached.add(c)
                stack.append(c)
    if len(reached) != len(links):
        loop = next(name for name in links if name not in reached)
        raise RobotModelError(f"{urdf}: link {loop!r} is on a loop of joints, not below the root; a URDF is a tree")


def _check_link_numbers(link: ET.Element, where: str) -> None:
    """A link's mass in [0, MAX_MASS], inertia and origins finite and a robot's size, visuals' geometry."""
    inertial = link.find("inertial")
    if inertial is not None:
        mass = inertial.find("mass")
        m = _floats(mass.get("value") if mass is not None else None, 1, "mass", where)
        if m is not None and not 0.0 <= m[0] <= MAX_MASS:
            raise RobotModelError(f"{where}: mass {m[0]:g} kg must be in [0, {MAX_MASS:g}]")
        inertia = inertial.find("inertia")
        if inertia is not None:
            for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                v = _floats(inertia.get(key), 1, f"inertia {key}", where)
                if v is not None and abs(v[0]) > MAX_MASS:
                    raise RobotModelError(f"{where}: inertia {key} = {v[0]:g} is not a robot's")
        origin = inertial.find("origin")
        if origin is not None:
            _floats(origin.get("xyz"), 3, "inertial origin xyz", where, bound=MAX_LENGTH)
            _floats(origin.get("rpy"), 3, "inertial origin rpy", where, bound=MAX_LENGTH)
    for tag in ("visual", "collision"):
        for el in link.findall(tag):
            origin = el.find("origin")
            if origin is not None:
                _floats(origin.get("xyz"), 3, f"{tag} origin xyz", where, bound=MAX_LENGTH)
                _floats(origin.get("rpy"), 3, f"{tag} origin rpy", where, bound=MAX_LENGTH)
            if tag == "visual":  # collisions are not read (nothing here collides)
                _check_geometry(el, tag, where)
            else:
                _check_collision_shape(el, where)


def _check_collision_shape(el: ET.Element, where: str) -> None:
    """A collision is not read here, but the URDF parser reads its shape: one that is not URDF's
    (PyBullet's ``<plane>`` and ``<cdf>``) is named here, not as the parser's "Unknown tag"."""
    geom = el.find("geometry")
    children = [] if geom is None else list(geom)
    if children and not any(c.tag in _SHAPES for c in children):
        other = children[0].tag
        raise RobotModelError(
            f"{where}: its <collision> has <{other}>, which is not a URDF shape (another simulator's extension); "
            f"replace it by one of {', '.join(f'<{k}>' for k in _SHAPES)} or remove that <collision>"
        )


def check_mimic(root: ET.Element, urdf: Path) -> None:
    """Check every moving joint's ``<mimic>`` (after :func:`check_tree`): it names another moving
    joint, which is no mimic joint itself (so no cycle and no chain) and not below it in the tree
    (Pinocchio builds a leader before its followers), with a finite multiplier of size at most
    :data:`MAX_MULTIPLIER` and a finite offset of size at most :data:`MAX_LENGTH`.

    Raises:
        RobotModelError: The first defect, in one line naming the file, the joint and its leader.
    """
    joints = {j.get("name") or "?": j for j in root.findall("joint")}
    mimic = {name: j.find("mimic") for name, j in joints.items() if j.get("type") in _MOVING}
    leaders = {name: el.get("joint") or "" for name, el in mimic.items() if el is not None}
    parent_of = {}  # link -> (joint above it, its parent link)
    for name, j in joints.items():
        parent_of[j.find("child").get("link")] = (name, j.find("parent").get("link"))  # type: ignore[union-attr]
    for name, leader in leaders.items():
        where = f"{urdf}: joint {name!r}"
        el = mimic[name]
        for key, bound in (("multiplier", MAX_MULTIPLIER), ("offset", MAX_LENGTH)):
            _floats(el.get(key), 1, f"mimic {key}", where, bound=bound)  # type: ignore[union-attr]
        if not leader:
            raise RobotModelError(f'{where}: its <mimic> names no joint; give <mimic joint="LEADER"/>')
        if leader == name:
            raise RobotModelError(
                f"{where} mimics itself; name the joint it follows in <mimic joint=...>, or drop the <mimic>"
            )
        if leader not in joints:
            raise RobotModelError(
                f"{where} mimics {leader!r}, which is not a joint of this URDF; name one of its joints"
            )
        if leader not in mimic:
            raise RobotModelError(f"{where} mimics {leader!r}, a fixed joint; a leader must move")
        if leader in leaders:
            cycle, nxt = [name, leader], leaders[leader]
            while nxt in leaders and nxt not in cycle:
                cycle.append(nxt)
                nxt = leaders[nxt]
            if nxt in cycle:
                loop = " -> ".join(cycle[cycle.index(nxt) :] + [nxt])
                raise RobotModelError(
                    f"{where}: its mimic joints form a cycle ({loop}); one joint of a group must lead"
                )
            raise RobotModelError(
                f"{where} mimics {leader!r}, which mimics {leaders[leader]!r} itself; make {name!r} mimic "
                f"{leaders[leader]!r} directly (its multiplier and offset composed)"
            )
        link = joints[leader].find("parent").get("link")  # type: ignore[union-attr]
        while link in parent_of:  # up from the leader: is the follower on the way to the root?
            above, link = parent_of[link]
            if above == name:
                raise RobotModelError(
                    f"{where} mimics {leader!r}, which is below it in the tree; a leader must come before its "
                    "mimic joints (mimic the joint above, or swap the two)"
                )


def _check_geometry(el: ET.Element, tag: str, where: str) -> None:
    """A visual needs one <geometry> holding one known shape with its attributes (other tags in it
    are ignored, as urdfdom ignores them)."""
    geom = el.find("geometry")
    children = [] if geom is None else list(geom)
    shapes = [c for c in children if c.tag in _SHAPES]
    if len(shapes) != 1:
        found = ", ".join(f"<{c.tag}>" for c in children) or "nothing"
        raise RobotModelError(
            f"{where}: its <{tag}> needs a <geometry> with one of {', '.join(f'<{k}>' for k in _SHAPES)}; found {found}"
        )
    shape = shapes[0]
    for attr, count in _SHAPES[shape.tag]:
        v = _floats(shape.get(attr), count, f"{tag} {shape.tag} {attr}", where, bound=MAX_LENGTH)
        if v is None or any(x < 0 for x in v):
            raise RobotModelError(f"{where}: its {tag} <{shape.tag}> needs {attr} = {count} numbers >= 0")
    if shape.tag == "mesh":
        if not shape.get("filename"):
            raise RobotModelError(f"{where}: a <mesh> of its {tag} has no filename")
        scale = shape.get("scale")
        if scale is not None:  # urdfdom reads the first three; they must be numbers
            _floats(" ".join(scale.split()[:3]), 3, f"{tag} mesh scale", where, bound=MAX_LENGTH)


def package_reference(filename: str) -> tuple[str, str] | None:
    """``(package, path inside it)`` of a ``package://`` reference, or None for any other.

    ``package:///pkg/rest`` (an empty host, as example-robot-data writes) names package ``pkg``
    as ``package://pkg/rest`` does.
    """
    if not filename.startswith("package://"):
        return None
    pkg, _, tail = filename[len("package://") :].lstrip("/").partition("/")
    return pkg, tail


#: How many folders one search of a package folder lists (a ``--package-dir`` of a whole disk is
#: searched this far, then given up).
_PACKAGE_SCAN = 4000
_PACKAGE_XML_BYTES = 1 << 20
_NAMES: dict[Path, str | None] = {}


def _package_name(folder: Path) -> str | None:
    """The ``<name>`` of the ``package.xml`` in ``folder`` (None: none, or not readable)."""
    if folder not in _NAMES:
        import re

        name = None
        try:
            xml = folder / "package.xml"
            if xml.is_file() and xml.stat().st_size <= _PACKAGE_XML_BYTES:
                m = re.search(r"<name>\s*([^<\s]+)\s*</name>", xml.read_text(errors="replace"))
                name = m.group(1) if m else None
        except (OSError, ValueError):
            pass
        _NAMES[folder] = name
    return _NAMES[folder]


def _is_package(folder: Path, pkg: str) -> bool:
    """Whether ``folder`` is package ``pkg``: named so, or holding a package.xml of that name."""
    try:
        return folder.is_dir() and (folder.name == pkg or _package_name(folder) == pkg)
    except (OSError, ValueError):
        return False


def _package_below(top: Path, pkg: str) -> Path | None:
    """Package ``pkg`` at ``top``, as ``top/pkg``, or in the folders below ``top`` (breadth first,
    at most :data:`_PACKAGE_SCAN` folders listed; hidden folders skipped): what ROS does with
    each entry of ``ROS_PACKAGE_PATH``."""
    import os

    if _is_package(top, pkg):
        return top
    if _is_package(top / pkg, pkg):
        return top / pkg
    queue, listed = [top], 0
    while queue and listed < _PACKAGE_SCAN:
        d = queue.pop(0)
        listed += 1
        try:
            with os.scandir(d) as it:
                subs = sorted(Path(e.path) for e in it if e.is_dir() and not e.name.startswith("."))
        except (OSError, ValueError):
            continue
        for sub in subs:
            if _package_name(sub) == pkg:
                return sub
        queue.extend(subs)
    return None


def find_package(pkg: str, urdf_dir: Path, package_dirs: Sequence[str | Path] = ()) -> Path | None:
    """The folder of ROS package ``pkg`` (a folder named so, or holding a ``package.xml`` of that
    ``<name>``), searched in this order: the folders given (``--package-dir``, each the package
    itself, its parent, or a folder above it), the URDF's folder and its ancestors (each the
    package itself, or holding it as a subfolder), then each entry of ``ROS_PACKAGE_PATH``.
    None when it is nowhere."""
    import os

    if not pkg or pkg in (".", "..") or "/" in pkg or "\x00" in pkg:
        return None
    for d in package_dirs:
        found = _package_below(Path(d).expanduser(), pkg)
        if found is not None:
            return found
    for a in (urdf_dir, *urdf_dir.parents):
        for cand in (a, a / pkg):
            if _is_package(cand, pkg):
                return cand
    for d in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep):
        if d and os.path.isabs(d):
            found = _package_below(Path(d), pkg)
            if found is not None:
                return found
    return None


def ros_package_roots(filename: str) -> list[Path]:
    """The package folder a ``package://`` reference resolves to through ``ROS_PACKAGE_PATH`` (a
    setting of the user's, so a recording may embed from it), or none."""
    import os

    ref = package_reference(filename)
    if ref is None:
        return []
    for d in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep):
        if d and os.path.isabs(d):
            found = _package_below(Path(d), ref[0])
            if found is not None:
                return [found]
    return []


def _file(p: Path) -> Path | None:
    try:
        return p if p.is_file() else None
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        return None


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: Sequence[str | Path] = ()) -> Path | None:
    """The file a URDF mesh reference names, or None when it is not there.

    ``package://pkg/rest`` (and ``package:///pkg/rest``) is ``rest`` inside package ``pkg``'s
    folder (:func:`find_package`: the folders given, the URDF's ancestors, ``ROS_PACKAGE_PATH``),
    or else ``DIR/rest`` for a folder ``DIR`` given; ``file://`` and absolute paths are taken as
    they are, anything else relative to the URDF.
    """
    ref = package_reference(filename)
    if ref is not None:
        pkg, tail = ref
        folder = find_package(pkg, Path(urdf_dir), package_dirs)
        if folder is not None and tail and _file(folder / tail) is not None:
            return folder / tail
        for d in package_dirs:
            if tail and _file(Path(d) / tail) is not None:
                return Path(d) / tail
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    p = Path(filename)
    return _file(p if p.is_absolute() else urdf_dir / p)


def inspect_urdf(path: str | Path, package_dirs: Sequence[str | Path] = (), base: Path | None = None) -> UrdfReport:
    """Parse a URDF once with yourdfpy (meshes not loaded) and report on it.

    ``base``: the folder its relative mesh paths and ``package://`` searches start from (default
    the URDF's; a URDF expanded from xacro gives the xacro file's).

    Raises:
        RobotModelError: The file is not a readable URDF (one line, naming it).
    """
    import yourdfpy

    urdf = Path(path)
    xml_root = check_urdf(urdf)  # the XML, the joint kinds and the tree, before yourdfpy walks it
    logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)  # it logs errors it recovers from
    try:
        with warnings.catch_warnings():  # trimesh and numpy warn about what the tree check already passed
            warnings.simplefilter("ignore")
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
    rep = UrdfReport(path=urdf, root=root_link(xml_root))
    children: dict[str, list] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j)
        rep.joint_types[j.name] = j.type
        if j.type in ("revolute", "prismatic") and j.limit is None:
            rep.no_limit.append(j.name)
        if j.mimic is not None and j.type != "fixed":
            mult, off = j.mimic.multiplier, j.mimic.offset  # a multiplier of 0 holds the joint at its offset
            rep.mimic[j.name] = (
                j.mimic.joint,
                1.0 if mult is None else float(mult),
                0.0 if off is None else float(off),
            )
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

    rep.inertial_links = sum(1 for name in links if any(mass_of([name])))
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
    efforts = {
        j.name: float(j.limit.effort) if (j.limit is not None and j.limit.effort is not None) else 0.0 for j in moving
    }
    if len(efforts) >= 3 and len(set(efforts.values())) == 1 and next(iter(efforts.values())) > 0:
        rep.placeholder_efforts = dict(efforts)  # one number for joints of different loads: all or none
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
    rep.hands = find_hands(rep.root, children, rep.mimic)
    grip = list(dict.fromkeys(by_name + end_pairs + [j for js in rep.hands.values() for j in js]))
    rep.grippers = [] if len(grip) == len(names) else grip  # a robot that is one finger keeps it
    _report_visuals(robot, base or urdf.parent, package_dirs, rep)
    return rep


def _report_visuals(robot: Any, base: Path, package_dirs: Sequence[str | Path], rep: UrdfReport) -> None:
    """Into ``rep``: every visual's mesh (resolved against the URDF's folder and ``package_dirs``)
    and each link's colour (its first visual's material, or a material declared once at the top)."""
    named = {
        m.name: m.color.rgba
        for m in getattr(robot, "materials", []) or []
        if m.name and m.color is not None and m.color.rgba is not None
    }
    for link in robot.links:
        for v in link.visuals:
            if v.geometry is not None and v.geometry.mesh is not None:
                fn = v.geometry.mesh.filename
                rep.meshes.append(MeshRef(link.name, fn, resolve_mesh(fn, base, package_dirs)))
        for v in link.visuals:
            mat = v.material
            rgba = None
            if mat is not None and mat.color is not None and mat.color.rgba is not None:
                rgba = mat.color.rgba
            elif mat is not None and mat.name in named:
                rgba = named[mat.name]
            if rgba is not None:
                rep.colours[link.name] = tuple(float(x) for x in rgba)  # type: ignore[assignment]
                break


def find_hands(
    root: str, children: dict[str, list], mimic: Mapping[str, tuple[str, float, float]] | None = None
) -> dict[str, list[str]]:
    """Hands by structure: each link from which at least :data:`HAND_FINGERS` fingers branch (the
    moving joints reached from it through fixed joints only, each the start of a serial chain of at
    most :data:`FINGER_JOINTS` moving joints reaching at most :data:`FINGER_REACH`), with at least
    :data:`HAND_ARM_JOINTS` moving joints above it (an arm besides). Returns link -> the moving
    joints of its subtree, from the root down (a mimic joint whose leader is outside is left out).

    ``children``: link -> the yourdfpy joints whose parent it is.
    """
    hands: dict[str, list[str]] = {}
    stack = [(root, 0)]  # (link, moving joints above it)
    while stack:
        link, above = stack.pop()
        fingers = _frontier(link, children)
        if above >= HAND_ARM_JOINTS and len(fingers) >= HAND_FINGERS and all(_is_finger(j, children) for j in fingers):
            joints = [j.name for j in _descendant_joints(link, children) if j.type in _MOVING]
            palms = {j.parent for j in fingers}  # named by the link the fingers start from, where it is one
            hands[palms.pop() if len(palms) == 1 else link] = [
                j for j in joints if j not in (mimic or {}) or (mimic or {})[j][0] in joints
            ]
            continue
        for j in children.get(link, []):
            stack.append((j.child, above + (j.type in _MOVING)))
    return hands


def _frontier(link: str, children: dict[str, list]) -> list:
    """The moving joints reached from ``link`` through fixed joints only."""
    out, stack = [], [link]
    while stack:
        for j in children.get(stack.pop(), []):
            if j.type in _MOVING:
                out.append(j)
            else:
                stack.append(j.child)
    return out


def _is_finger(joint: Any, children: dict[str, list]) -> bool:
    """A serial chain from ``joint``: no branching among its moving joints, at most
    :data:`FINGER_JOINTS` of them, reaching at most :data:`FINGER_REACH` past the joint."""
    count, link = 1, joint.child
    while True:
        nxt = _frontier(link, children)
        if not nxt:
            return _reach(joint.child, children) <= FINGER_REACH
        if len(nxt) > 1 or count >= FINGER_JOINTS:
            return False
        count, link = count + 1, nxt[0].child


def _descendant_joints(link: str, children: dict[str, list]) -> list:
    out, stack = [], [link]
    while stack:
        for j in children.get(stack.pop(), []):
            out.append(j)
            stack.append(j.child)
    return out


def _reach(link: str, children: dict[str, list]) -> float:
    """The longest chain of joint offsets below a link [m]: the lever its subtree can have
    (iterative: the tree was checked, so the walk ends)."""
    best = 0.0
    stack = [(link, 0.0)]
    while stack:
        name, depth = stack.pop()
        best = max(best, depth)
        for j in children.get(name, []):
            off = 0.0 if j.origin is None else math.sqrt(float((j.origin[:3, 3] ** 2).sum()))
            stack.append((j.child, depth + off))
    return best


def lock_arguments(model: Any, locked: Mapping[str, float]) -> tuple[list[int], Any]:
    """(joint ids, reference configuration) for ``pin.buildReducedModel``: locked joints at their values."""
    import pinocchio as pin

    q_ref = pin.neutral(model)
    ids = []
    for name, value in locked.items():
        jid = model.getJointId(name)
        ids.append(jid)
        jm = model.joints[jid]
        if jm.nq == 2:  # a continuous joint: (cos, sin) of its angle
            q_ref[jm.idx_q : jm.idx_q + 2] = math.cos(value), math.sin(value)
        else:
            q_ref[jm.idx_q] = value
    return ids, q_ref


#: Appended to every frame name that is not a joint's while Pinocchio reduces a model.
_FRAME_TAG = "\x00nlinkbln-frame"


def reduced_model(model: Any, locked: Mapping[str, float], geometry: Sequence[Any] = ()) -> Any:
    """``pin.buildReducedModel`` with the ``locked`` joints (name -> position) frozen; with
    ``geometry`` (GeometryModels) the pair (model, [geometry models]) as Pinocchio returns it.

    Pinocchio looks frames up by name while it reduces, and refuses a URDF whose joint and link
    share a name ("Several frames match the filter"; URDF keeps the two apart). Every frame that
    is not a joint's is renamed for the reduction, and given its name back after; joints are
    named by their ids (:func:`lock_arguments`).
    """
    import pinocchio as pin

    work = model.copy()
    for frame in work.frames:
        if frame.type != pin.FrameType.JOINT:
            frame.name += _FRAME_TAG
    out = pin.buildReducedModel(work, list(geometry), *lock_arguments(work, locked)) if geometry else (
        pin.buildReducedModel(work, *lock_arguments(work, locked)))  # fmt: skip
    reduced = out[0] if geometry else out
    for frame in reduced.frames:
        frame.name = frame.name.removesuffix(_FRAME_TAG)
    return out
