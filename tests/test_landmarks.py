import numpy as np
import pytest

from cfr_addon.engine.geodesic import HeatGeodesics
from cfr_addon.engine.landmarks import (
    Frame,
    as_source,
    backward_area_fraction,
    crop_by_plane,
    crop_by_radius,
    estimate_frame,
    find_mid_brow,
    find_nose_tip,
)
from cfr_addon.engine.mesh import MeshError, TriMesh
from cfr_addon.engine.shapes import face_surface, icosphere


@pytest.fixture(scope="module")
def face():
    return face_surface(1.5)


def random_rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_frame_is_orthonormal_and_names_the_subjects_right():
    f = Frame.blender_front()
    assert np.allclose(f.right, [-1, 0, 0])  # the subject's right is -X in front view
    g = Frame(np.array([0, -2.0, 0.3]), np.array([0, 0.1, 5.0]))
    assert np.isclose(np.linalg.norm(g.forward), 1) and abs(g.forward @ g.up) < 1e-12
    with pytest.raises(ValueError):
        Frame(np.array([0, 1.0, 0]), np.array([0, 2.0, 0]))


def test_nose_tip_is_the_most_forward_central_point_and_ignores_spikes(face):
    fr = Frame.blender_front()
    tip = find_nose_tip(face, fr)
    x = face.vertices
    central = np.abs(x[:, 0]) < 10
    assert x[tip, 1] == x[central, 1].min()  # (two mirror vertices tie on this face)
    # a noise spike far out on the cheek, taller than the nose, is not taken
    v = x.copy()
    cheek = int(np.argmin(np.linalg.norm(x - [15, x[tip, 1] + 10, -10], axis=1)))
    v[cheek, 1] -= 25.0
    assert find_nose_tip(face.with_vertices(v), fr) == tip


def test_landmarks_move_with_the_face(face):
    fr = Frame.blender_front()
    tip = find_nose_tip(face, fr)
    mb = find_mid_brow(face, as_source(face, tip), fr)
    r, t = random_rotation(3), np.array([10.0, -40.0, 7.0])
    moved = face.with_vertices(face.vertices @ r.T + t)
    fr2 = fr.rotated(r)
    tip2 = find_nose_tip(moved, fr2)
    assert tip2 == tip
    mb2 = find_mid_brow(moved, as_source(moved, tip2), fr2)
    assert np.allclose(mb2, r @ mb + t, atol=1e-6)


def test_mid_brow_sits_on_the_midline_at_the_brow(face):
    fr = Frame.blender_front()
    tip = find_nose_tip(face, fr)
    mb = find_mid_brow(face, as_source(face, tip), fr)
    assert abs(mb[0] - face.vertices[tip, 0]) < 1e-6  # in the sagittal plane of the tip
    # the stylised face's brow ridge bump is centred 48 mm above the tip, nasion below it
    assert 38 < mb[2] - face.vertices[tip, 2] < 62


def test_estimate_frame(face):
    fr = estimate_frame(face)
    assert np.degrees(np.arccos(fr.forward @ [0, -1, 0])) < 30
    assert fr.up @ [0, 0, 1] > 0.85
    sphere = icosphere(3)
    assert np.allclose(estimate_frame(sphere).forward, [0, -1, 0])  # falls back to the hint
    assert backward_area_fraction(sphere, Frame.blender_front()) > 0.2
    assert backward_area_fraction(face, Frame.blender_front()) < 0.02


def head_with_nose():
    s = icosphere(5, radius=90.0)
    v = s.vertices.copy()
    d = np.linalg.norm(v / 90.0 - [0, -1, 0], axis=1)
    v[:, 1] -= 25.0 * np.exp(-(d / 0.15) ** 2)  # a nose toward -Y
    return TriMesh(v, s.faces)


def test_crops_turn_a_closed_head_into_an_open_face():
    head = head_with_nose()
    fr = Frame.blender_front()
    tip = find_nose_tip(head, fr)
    assert head.vertices[tip, 1] < -110
    src = as_source(head, tip)
    cut = crop_by_radius(head, src, 100.0)
    assert len(cut.mesh.boundary_loops) == 1
    d = HeatGeodesics(head).distance(src)
    assert d[cut.vertex_map].max() <= 100.0 + 1e-9
    assert np.allclose(head.vertices[cut.vertex_map], cut.mesh.vertices)
    flat = crop_by_plane(head, src, fr, depth=80.0)
    behind = head.vertices[tip, 1] - flat.mesh.vertices[:, 1]
    assert len(flat.mesh.boundary_loops) == 1 and behind.min() >= -80.0 - 1e-9
    with pytest.raises(MeshError, match="no boundary"):
        crop_by_radius(head, src, 1e4)


def test_manual_sources():
    m = face_surface(2.0)
    p = as_source(m, m.vertices[100] + m.vertex_normals[100] * 3.0)
    assert np.allclose(p.xyz(m)[0], m.vertices[100], atol=0.5)
    assert np.allclose(as_source(m, 100).xyz(m)[0], m.vertices[100])
    with pytest.raises(ValueError):
        as_source(m, m.n_vertices)
    with pytest.raises(ValueError):
        as_source(m, np.array([np.nan, 0, 0]))


def test_wrong_units_and_a_face_turned_away_are_refused():
    from cfr_addon.engine.landmarks import prepare_face

    face = face_surface(2.0)
    with pytest.raises(MeshError, match="metres"):
        prepare_face(face.with_vertices(face.vertices / 1000.0))
    with pytest.raises(MeshError, match="centimetres"):
        prepare_face(face.with_vertices(face.vertices / 10.0))
    with pytest.raises(MeshError, match="millimetres read as metres"):
        prepare_face(face.with_vertices(face.vertices * 1000.0))
    turned = face.with_vertices(face.vertices * [-1.0, -1.0, 1.0])  # 180 degrees about Z
    with pytest.raises(MeshError, match="toward -Y"):
        prepare_face(turned)
    assert prepare_face(face).mesh.n_vertices > 0
    assert prepare_face(turned, Frame(np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))).cropped \
        is False
