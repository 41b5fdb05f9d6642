"""Decimated visual meshes: fewer triangles for the cameras to draw, the physics untouched.

A frame of the image preset costs nearly all its time in ``mjr_render`` transforming the arms'
~57k mesh triangles (envs/bench.py), most of them in parts that cover a few pixels at 60x80
(each arm's ``7_gripper``: 9000, ``9_gripper_bar``: 7588). ``RenderSettings.mesh_detail`` < 1
draws quadric-decimated copies of the scene's meshes instead (Fast-Quadric-Mesh-Simplification
through the ``fast-simplification`` package: https://github.com/pyvista/fast-simplification).

The physics must stay byte-identical, and MuJoCo collides a mesh geom through the convex hull of
its mesh, so no colliding geom may see a decimated mesh. gym-aloha's arms draw and collide with
the same geoms (every arm geom but ``1_base`` has contype = conaffinity = 1), so the rewrite
(:func:`decimate_visual_meshes`, on the scene's MJCF text and its virtual file system):

* leaves every original ``<mesh>`` as it is and adds a decimated copy (a new asset, a new STL
  file in the assets dict) next to it;
* points a drawn geom that collides with nothing (``1_base``) at the copy;
* splits a drawn geom that collides: the geom stays as it was, on the original mesh, but moves
  to geom group 3, which cameras do not draw (MuJoCo's default ``mjvOption`` shows groups 0-2);
  a twin ``<name>__visual`` right after it in the same body, with the same attributes, draws the
  copy in the original group with contype = conaffinity = 0 (it collides with nothing) and
  mass 0 (it adds no inertia even where a body's inertia comes from its geoms).

The simplifier rejects a collapse that would leave a sliver triangle, and a third of the
CAD-exported gripper's and gripper bar's triangles are slivers already: they stop at about 5400
of 9000 and 2800 of 7588 triangles, so a detail below ~0.25 removes little more.

Group, a name and a non-colliding massless geom are all the physics sees of it; tests check
that qpos and env_state stay byte-identical over an expert episode (tests/test_envs.py).
Meshes under :data:`MIN_FACES` triangles (the 12-triangle table top) are drawn as they are:
they cost nothing and a box decimated to a tenth is no longer a box. Geoms are matched to the
XML by name, so an unnamed geom is drawn as it is. Everything is deterministic (sorted, no
randomness in the simplifier) and cached per process. The decimated STL files are also cached on
disk (:func:`mesh_cache_dir`), keyed by the original file's bytes, the fraction and the
simplifier's version: an evaluation's 50 environment processes and a stage's demo workers would
each spend ~0.8 s decimating the same meshes (22-33 s to make 50 image envs at 0.25 against 7-18 s
at 1), and read the files back in milliseconds instead.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import importlib.metadata
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path, PurePosixPath

import mujoco
import numpy as np

MIN_FACES = 200
"""Meshes with fewer triangles are drawn undecimated."""

HIDDEN_GROUP = 3
"""Geom group of a colliding geom whose drawing moved to its ``__visual`` twin: MuJoCo's default
visual options (``mjv_defaultOption``, which dm_control's cameras use) draw groups 0, 1, 2."""

VISUAL_SUFFIX = "__visual"

_STL_HEADER = 80
_STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def read_binary_stl(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) float32, shared between faces, and faces (m, 3) int64 of a binary STL.

    STL stores each triangle's three corners; identical corners become one vertex (the
    simplifier collapses edges between shared vertices and would leave a triangle soup alone).
    """
    if len(data) < _STL_HEADER + 4:
        raise ValueError("not a binary STL file (shorter than its header)")
    n = int(np.frombuffer(data, "<u4", 1, _STL_HEADER)[0])
    if len(data) != _STL_HEADER + 4 + n * _STL_RECORD.itemsize:
        raise ValueError(f"not a binary STL file of {n} triangles ({len(data)} bytes)")
    rec = np.frombuffer(data, _STL_RECORD, n, _STL_HEADER + 4)
    corners = rec["v"].reshape(-1, 3)
    verts, inverse = np.unique(corners, axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3).astype(np.int64)


def write_binary_stl(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A binary STL of ``faces`` (m, 3) indexing ``vertices`` (n, 3), with unit face normals."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    rec = np.zeros(len(tri), _STL_RECORD)
    rec["normal"] = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    rec["v"] = tri
    header = b"hactvq decimated mesh".ljust(_STL_HEADER, b" ")
    return header + np.uint32(len(tri)).tobytes() + rec.tobytes()


def mesh_cache_dir() -> Path:
    """Where decimated meshes are kept between processes: ``$HACTVQ_MESH_CACHE``, else
    ``$XDG_CACHE_HOME/hactvq/meshes`` (``~/.cache/hactvq/meshes``), like torch hub's cache. It
    holds only what decimating again would give (a cache miss costs time, not results)."""
    if os.environ.get("HACTVQ_MESH_CACHE"):
        return Path(os.environ["HACTVQ_MESH_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hactvq" / "meshes"


@functools.lru_cache(maxsize=128)
def decimated_stl(data: bytes, fraction: float) -> bytes:
    """The binary STL ``data`` quadric-decimated to about ``fraction`` of its triangles (from
    the disk cache when an earlier process made it)."""
    version = importlib.metadata.version("fast-simplification")
    key = hashlib.sha256(data + f"|{fraction!r}|{version}".encode()).hexdigest()
    path = mesh_cache_dir() / f"{key}.stl"
    try:
        cached = path.read_bytes()
        read_binary_stl(cached)  # a truncated or foreign file is made again
        return cached
    except (OSError, ValueError):
        pass
    out = _decimate(data, fraction)
    _store(path, out)
    return out


def _decimate(data: bytes, fraction: float) -> bytes:
    import fast_simplification  # only a render setting below 1 needs it

    verts, faces = read_binary_stl(data)
    target = max(4, round(fraction * len(faces)))
    points, tris = fast_simplification.simplify(verts, faces, target_count=target)
    return write_binary_stl(points, tris)


def _store(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a temporary file renamed: processes that
    decimate at once each rename a whole file); an unwritable cache only costs time."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def _mesh_name(el: ET.Element) -> str:
    # MuJoCo names an unnamed <mesh> after its file's stem
    return el.get("name") or PurePosixPath(el.get("file", "")).stem


def _copy_name(mesh: str, fraction: float) -> str:
    return f"{mesh}__detail{fraction:g}"


def _plan(xml: str, assets: Mapping[str, bytes]) -> tuple[dict[str, str], dict[str, bool]]:
    """From the compiled scene: {drawn mesh geom name: its mesh's name} for meshes of at least
    :data:`MIN_FACES` triangles, and {geom name: collides?}. Compiling resolves defaults,
    classes and includes the way the loader will, which reading the XML by hand would not."""
    m = mujoco.MjModel.from_xml_string(xml, dict(assets))
    geom_mesh: dict[str, str] = {}
    collides: dict[str, bool] = {}
    for g in range(m.ngeom):
        name = m.geom(g).name
        if not name or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        k = int(m.geom_dataid[g])
        if int(m.geom_group[g]) >= HIDDEN_GROUP or int(m.mesh_facenum[k]) < MIN_FACES:
            continue
        geom_mesh[name] = m.mesh(k).name
        collides[name] = bool(m.geom_contype[g] or m.geom_conaffinity[g])
    return geom_mesh, collides


@functools.lru_cache(maxsize=16)
def _rewrite(
    xml: str, assets_items: tuple[tuple[str, bytes], ...], fraction: float
) -> tuple[str, tuple[tuple[str, bytes], ...]]:
    assets = dict(assets_items)
    geom_mesh, collides = _plan(xml, assets)
    # every MJCF text of the scene: the top file and the includable ones of the file system
    texts = {None: xml} | {k: v.decode() for k, v in assets.items() if k.lower().endswith(".xml")}
    roots = {k: ET.fromstring(t) for k, t in texts.items()}
    changed: set[str | None] = set()
    new_files: dict[str, bytes] = {}
    copied: set[str] = set()  # meshes with a decimated copy (an STL file of the file system)
    for key, root in roots.items():
        for parent in list(root.iter()):  # a snapshot: the loop inserts elements
            for el in list(parent):
                if el.tag != "mesh" or _mesh_name(el) not in geom_mesh.values():
                    continue
                file = el.get("file", "")
                if not file.lower().endswith(".stl") or file not in assets:
                    continue  # an inline or non-STL mesh is drawn as it is
                stem = PurePosixPath(file)
                new_file = str(stem.with_name(f"{stem.stem}__detail{fraction:g}.stl"))
                new_files[new_file] = decimated_stl(assets[file], fraction)
                twin = copy.deepcopy(el)
                twin.set("name", _copy_name(_mesh_name(el), fraction))
                twin.set("file", new_file)
                parent.insert(list(parent).index(el) + 1, twin)
                copied.add(_mesh_name(el))
                changed.add(key)
    for key, root in roots.items():
        for parent in list(root.iter()):
            for el in list(parent):
                name = el.get("name", "")
                if el.tag != "geom" or geom_mesh.get(name) not in copied:
                    continue
                new_mesh = _copy_name(geom_mesh[name], fraction)
                if not collides[name]:
                    el.set("mesh", new_mesh)
                else:
                    twin = copy.deepcopy(el)
                    twin.attrib.update(
                        name=name + VISUAL_SUFFIX,
                        mesh=new_mesh,
                        contype="0",
                        conaffinity="0",
                        mass="0",
                    )
                    el.set("group", str(HIDDEN_GROUP))
                    parent.insert(list(parent).index(el) + 1, twin)
                changed.add(key)
    for key in sorted(k for k in changed if k is not None):
        assets[key] = ET.tostring(roots[key], encoding="unicode").encode()
    out_xml = ET.tostring(roots[None], encoding="unicode") if None in changed else xml
    assets.update(new_files)
    return out_xml, tuple(sorted(assets.items()))


def decimate_visual_meshes(
    xml: str, assets: Mapping[str, bytes], fraction: float
) -> tuple[str, dict[str, bytes]]:
    """The scene ``xml`` + file system ``assets`` with its drawn meshes decimated to about
    ``fraction`` of their triangles, the physics as it was (see the module docstring).
    ``fraction`` 1: the scene as given."""
    fraction = float(fraction)
    if not 0 < fraction <= 1:
        raise ValueError(f"mesh detail must be in (0, 1], got {fraction!r}")
    if fraction == 1:
        return xml, dict(assets)
    out_xml, items = _rewrite(xml, tuple(sorted(assets.items())), fraction)
    return out_xml, dict(items)
