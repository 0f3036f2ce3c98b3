"""Meshes on the way into a recording: resolved as urdfdom resolves them, checked, normalised.

:func:`loadable_visuals` rewrites a URDF's visual meshes to absolute paths (``file://`` paths
relative to the URDF's folder included), loads each once with trimesh, normalises OBJ files (the
browser's OBJ loader drops a file that mixes faces with and without texture coordinates, and the
link is then not drawn), and drops the visuals that cannot be read, naming their links, so that a
recording draws those links as the skeleton and keeps every other mesh.
"""

from __future__ import annotations

import atexit
import hashlib
import shutil
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .urdf import parse_xml, resolve_mesh

__all__ = ["loadable_visuals", "normalised_mesh"]

_CACHE: dict[str, Path | None] = {}
_FOLDER: list[Path] = []


def _folder() -> Path:
    if not _FOLDER:
        d = Path(tempfile.mkdtemp(prefix="nlinkbln-meshes-"))
        atexit.register(shutil.rmtree, d, True)
        _FOLDER.append(d)
    return _FOLDER[0]


def normalised_mesh(path: Path) -> Path | None:
    """The mesh as the recorder should give it to meshcat: the file itself (STL, DAE), a clean
    OBJ written by trimesh for an OBJ, or None when trimesh cannot read it (or it has no faces)."""
    key = f"{path}:{path.stat().st_mtime_ns}"
    if key in _CACHE:
        return _CACHE[key]
    out: Path | None = None
    try:
        import trimesh

        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            mesh = trimesh.load(str(path), force="mesh", process=False)
        if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) > 0 and np.all(np.isfinite(mesh.vertices)):
            if path.suffix.lower() == ".obj":
                out = _folder() / f"{hashlib.sha256(key.encode()).hexdigest()[:16]}.obj"
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    mesh.export(str(out), file_type="obj", include_texture=False, include_normals=False)
            else:
                out = path
    except Exception:  # trimesh and its readers raise many kinds: the link falls back to the skeleton
        out = None
    _CACHE[key] = out
    return out


def loadable_visuals(urdf: Path, package_dirs: Sequence[str | Path]) -> tuple[str, list[str], bool]:
    """(URDF text with every visual mesh loadable and absolute, links whose mesh was dropped,
    whether any visual is left)."""
    root = parse_xml(urdf)
    fallback: list[str] = []
    left = 0
    for link in root.findall("link"):
        for vis in list(link.findall("visual")):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                left += 1
                continue
            found = resolve_mesh(mesh.get("filename", ""), urdf.parent, package_dirs)
            use = normalised_mesh(found) if found is not None else None
            if use is None:
                link.remove(vis)
                fallback.append(link.get("name", "?"))
                continue
            mesh.set("filename", str(use.resolve()))
            left += 1
    return ET.tostring(root, encoding="unicode"), sorted(set(fallback)), left > 0
