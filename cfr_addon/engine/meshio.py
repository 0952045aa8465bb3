"""Minimal Wavefront OBJ reading and writing for triangle meshes and polylines.

For the headless engine (tests, cohorts on disk, demo outputs). Inside Blender the
extension uses Blender's own importers. Written by hand because numpy/scipy read no mesh
formats and a dependency for a few lines of text is not worth it; parsing is vectorised
(one numpy pass over the file's lines, no per-vertex Python work).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .mesh import MeshError, TriMesh


def write_obj(path: str | Path, mesh: TriMesh | None = None,
              polylines: list[np.ndarray] | None = None, header: str = "") -> None:
    """Write a mesh (mm) and/or polylines ((K, 3) arrays, as 'l' elements) to an OBJ file."""
    polylines = polylines or []
    parts = [f"# {line}\n" for line in header.splitlines()]
    offset = 0
    if mesh is not None:
        parts.append("o mesh\n")
        parts.append(_rows("v", mesh.vertices, "%.6f"))
        parts.append(_rows("f", mesh.faces + 1, "%d"))
        offset = mesh.n_vertices
    if polylines:
        parts.append("o lines\n")
        pts = np.vstack(polylines)
        parts.append(_rows("v", pts, "%.6f"))
        sizes = np.array([len(p) for p in polylines])
        starts = offset + np.cumsum(sizes) - sizes + 1
        for s, n in zip(starts, sizes, strict=True):  # one text line per polyline
            parts.append("l " + " ".join(map(str, range(s, s + n))) + "\n")
    Path(path).write_text("".join(parts))


def _rows(tag: str, a: np.ndarray, fmt: str) -> str:
    """Lines 'tag x y z' for every row of a (N, C); one %-formatting call for all rows."""
    if len(a) == 0:
        return ""
    line = tag + (" " + fmt) * a.shape[1] + "\n"
    return (line * len(a)) % tuple(a.ravel().tolist())


def read_obj(path: str | Path) -> TriMesh:
    """Read the vertices and faces of an OBJ file (polygons are fan-triangulated; texture
    and normal indices after '/' are ignored; negative indices are resolved)."""
    text = Path(path).read_text(errors="replace")
    lines = np.array(text.splitlines() or [""])
    tags = np.char.partition(np.char.strip(lines), " ")
    tag, rest = tags[:, 0], np.char.strip(tags[:, 2])
    vs = rest[tag == "v"]
    if vs.size == 0:
        raise MeshError(f"{path} has no vertices; is it an OBJ file?")
    try:
        v = np.loadtxt(vs, usecols=(0, 1, 2), ndmin=2)
    except ValueError as exc:
        raise MeshError(f"{path} has an unreadable vertex line ({exc}).") from None
    faces = []
    fl = rest[tag == "f"]
    if fl.size:
        # drop "/vt/vn" parts, then parse the face lines in one call per polygon size
        norm = re.sub(r"/\S*", "", "\n".join(fl.tolist()))
        norm = np.array(re.sub(r"[ \t]+", " ", norm).split("\n"))
        n_corner = np.char.count(norm, " ") + 1
        for k in np.unique(n_corner):  # a few distinct polygon sizes
            if k < 3:
                raise MeshError(f"{path} has a face with fewer than 3 corners.")
            try:
                idx = np.loadtxt(norm[n_corner == k], dtype=np.int64, ndmin=2)
            except ValueError as exc:
                raise MeshError(f"{path} has an unreadable face line ({exc}).") from None
            idx = np.where(idx > 0, idx - 1, len(v) + idx)
            fan = np.arange(1, k - 1)
            faces.append(np.stack([np.repeat(idx[:, :1], k - 2, axis=1), idx[:, fan],
                                   idx[:, fan + 1]], axis=2).reshape(-1, 3))
    f = np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64)
    return TriMesh(v, f)
