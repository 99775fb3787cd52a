"""Mesh files MuJoCo can read: STL and OBJ as they are, anything else converted once with trimesh.

MuJoCo's compiler reads STL, OBJ and MSH meshes only; HRP-4C's description ships COLLADA
(``.dae``). A converted mesh is written, once, as binary STL into a cache folder (given by the
caller: the service and the CLI pass ``app.settings.Settings.mesh_cache``; without one,
:data:`DEFAULT_CACHE_DIR`), named after a hash of
the source's absolute path, size and modification time so that an edited source is converted
again. The file is written to a temporary name and renamed, so that two processes converting
the same mesh never read half a file.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from engine.errors import RobotError

READABLE = (".stl", ".obj")


# the folder of a library user who names none (the settings' default when XDG_CACHE_HOME is unset)
DEFAULT_CACHE_DIR = Path.home() / ".cache" / "quadgait" / "meshes"


def readable_mesh(path: Path, cache_dir: Path | None = None) -> Path:
    """``path`` itself when MuJoCo reads it, else its STL conversion in ``cache_dir``.

    Raises:
        RobotError: a mesh file that does not exist or that trimesh cannot read.
    """
    path = Path(path)
    if not path.is_file():
        raise RobotError(f"mesh file {str(path)!r} does not exist", field="urdf")
    if path.suffix.lower() in READABLE:
        return path
    folder = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    st = path.stat()
    key = hashlib.sha1(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:16]
    out = folder / f"{path.stem}-{key}.stl"
    if out.is_file():
        return out
    import trimesh  # only robots with meshes MuJoCo cannot read need it

    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types (ValueError, ImportError for COLLADA...)
        raise RobotError(f"cannot convert mesh {str(path)!r} for MuJoCo: {exc}", field="urdf") from exc
    if mesh.is_empty:
        raise RobotError(f"mesh {str(path)!r} has no triangles", field="urdf")
    folder.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    mesh.export(str(tmp), file_type="stl")
    os.replace(tmp, out)
    return out
