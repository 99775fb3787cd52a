"""The 3-D view's decimated robot meshes (settings.viewer_mesh_faces, app.viewer.scene.decimate_meshes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.settings import Settings
from app.viewer.scene import MIN_MESH_FACES, UrdfCache, face_budgets, load_urdf
from engine.robots.registry import load_robot


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


@pytest.fixture(scope="module")
def full(talos):
    return load_urdf(Path(talos.urdf_path), talos.package_dirs, 0).scene.geometry


@pytest.fixture(scope="module")
def cached(talos):
    """A ``UrdfCache(10_000)`` after its first get, with the mesh files' (mtime, size) before it: the decimation
    to 10,000 faces made once for the module (seconds of CPU), judged by the cache test and the face bound's."""
    files = sorted(p for d in talos.package_dirs for p in Path(d).rglob("*") if p.is_file())
    before = {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in files}
    cache = UrdfCache(10_000)
    return cache, cache.get(talos), files, before


def _main_colors(geometry) -> dict[str, tuple]:
    return {k: tuple(int(c) for c in m.visual.main_color) for k, m in geometry.items()}


@pytest.mark.parametrize("max_faces", [0, 100, 5_000, 30_000, 10**6])
def test_face_budgets_are_proportional_with_a_floor_and_fit_the_total(max_faces):
    counts = [12, 64, 128, 500, 3_000, 24_000]
    b = face_budgets(counts, max_faces)
    floors = [min(n, MIN_MESH_FACES) for n in counts]
    assert all(f <= v <= n for f, v, n in zip(floors, b, counts))
    assert sum(b) <= max(max_faces, sum(floors))
    # a bigger mesh never gets fewer faces than a smaller one
    assert all(b[i] <= b[i + 1] for i in range(len(b) - 1))
    if max_faces >= sum(counts):
        assert b == counts


@pytest.mark.parametrize("max_faces", [20_000, 10_000])
def test_the_decimated_robot_has_at_most_the_faces_and_every_link_a_mesh(talos, full, cached, max_faces):
    # 10,000: the cache's (UrdfCache.get is load_urdf with its max_faces, test_the_cache_decimates_once...)
    small = (
        cached[1]
        if max_faces == cached[0].max_faces
        else load_urdf(Path(talos.urdf_path), talos.package_dirs, max_faces)
    ).scene.geometry
    assert sum(len(m.faces) for m in full.values()) > max_faces  # the setting has something to do
    assert sum(len(m.faces) for m in small.values()) <= max_faces
    assert set(small) == set(full)
    for k, m in small.items():
        assert 0 < len(m.faces) <= len(full[k].faces), k
        assert len(m.faces) >= 0.9 * min(len(full[k].faces), MIN_MESH_FACES), k  # its floor, to the decimator
        # still the link's shape where it was: the decimated mesh spans the original's box, to 5 % of its size
        size = np.linalg.norm(full[k].extents)
        assert np.allclose(m.bounds, full[k].bounds, atol=0.05 * size), k
    assert _main_colors(small) == _main_colors(full)  # the colours ViserUrdf shows


def test_a_budget_below_the_floors_keeps_every_link_at_its_floor(talos, full):
    # 52 links x 64 faces and the many-part meshes' least are above 1,000: each link keeps its floor
    small = load_urdf(Path(talos.urdf_path), talos.package_dirs, 1_000).scene.geometry
    assert set(small) == set(full)
    # the floor is the decimator's target, which it may undershoot by a few faces
    floor = {k: 0.9 * min(len(m.faces), MIN_MESH_FACES) for k, m in full.items()}
    assert all(floor[k] <= len(m.faces) <= len(full[k].faces) for k, m in small.items())
    assert sum(len(m.faces) for m in small.values()) < sum(len(m.faces) for m in full.values()) / 10


def test_zero_keeps_the_meshes_as_they_are(talos, full):
    assert Settings(viewer_mesh_faces=0).viewer_mesh_faces == 0  # the setting takes 0 (and refuses < 0)
    with pytest.raises(ValueError):
        Settings(viewer_mesh_faces=-1)
    again = UrdfCache(0).get(talos).scene.geometry
    assert {k: len(m.faces) for k, m in again.items()} == {k: len(m.faces) for k, m in full.items()}


def test_the_cache_decimates_once_per_robot_and_leaves_the_files(talos, cached):
    cache, first, files, before = cached
    assert cache.get(talos) is first
    assert sum(len(m.faces) for m in first.scene.geometry.values()) <= 10_000
    assert {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in files} == before


def test_the_viewer_decimates_with_the_setting():
    from app.viewer import Viewer

    assert Viewer(port=0, mesh_faces=1234).urdfs.max_faces == 1234  # not started: no server
    assert Viewer(port=0).urdfs.max_faces == 0
