"""The generated URDF: structure, limits equal model.py's, loads in yourdfpy and viser."""

from __future__ import annotations

import socket
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from app.robot import model as m
from app.robot import urdf


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PNP_CACHE_DIR", str(tmp_path / "cache"))


def test_offsets_match_the_iiwa14_r820() -> None:
    T = np.eye(4)
    z = []
    for j in m.ARM_JOINTS:
        T = T @ j.origin_matrix()
        z.append(T[:3, 3].copy())
    flange = (T @ m.T_LINK7_FLANGE)[:3, 3]
    # at q = 0 the arm stands straight up: J2 at 0.36, J4 at 0.78, J6 at 1.18, flange at 1.306
    np.testing.assert_allclose(z[1], [0, 0, 0.36], atol=1e-9)
    np.testing.assert_allclose(z[3], [0, 0, 0.78], atol=1e-9)
    np.testing.assert_allclose(z[5], [0, 0, 1.18], atol=1e-9)
    np.testing.assert_allclose(flange, [0, 0, 1.306], atol=1e-9)


def test_urdf_limits_equal_the_model() -> None:
    text = urdf.urdf_text()
    limits = urdf.joint_limits_from_urdf(text)
    assert set(limits) == set(m.ALL_JOINT_NAMES)
    for i, n in enumerate(m.ARM_JOINT_NAMES):
        assert limits[n] == pytest.approx((m.ARM_Q_MIN[i], m.ARM_Q_MAX[i]), abs=1e-12)
    for i, n in enumerate(m.HAND_JOINT_NAMES):
        assert limits[n] == pytest.approx((m.HAND_Q_MIN[i], m.HAND_Q_MAX[i]), abs=1e-12)
    root = ET.fromstring(text)
    vel = {
        j.get("name"): float(j.find("limit").get("velocity"))
        for j in root.iter("joint")
        if j.find("limit") is not None
    }
    np.testing.assert_allclose([vel[n] for n in m.ARM_JOINT_NAMES], m.ARM_VEL_LIMITS)
    np.testing.assert_allclose(np.rad2deg(m.ARM_Q_MAX), [170, 120, 170, 120, 170, 120, 175])
    np.testing.assert_allclose(np.rad2deg(m.ARM_VEL_LIMITS), [85, 85, 100, 75, 130, 135, 135])


def test_variants_and_mesh_paths(tmp_path) -> None:
    full = urdf.write_urdf(tmp_path)
    bare = urdf.write_urdf(tmp_path, visuals=False)
    arm = urdf.write_urdf(tmp_path, hand=False)
    assert full.name == "iiwa14_reflex.urdf"
    assert "<visual" in full.read_text() and "<visual" not in bare.read_text()
    assert "reflex" not in arm.read_text() and "lbr_iiwa_link_7" in arm.read_text()
    for el in ET.parse(full).getroot().iter("mesh"):
        path = el.get("filename")
        assert path.startswith("/") and path.endswith((".obj", ".stl"))
        assert (urdf.mesh_dir() / path.rsplit("/", 1)[1]).is_file()


def test_default_path_written_only_when_stale() -> None:
    p = urdf.default_urdf_path(visuals=False)
    assert p.parent == urdf.cache_dir() and p.is_file()
    mtime = p.stat().st_mtime_ns
    assert urdf.default_urdf_path(visuals=False) == p and p.stat().st_mtime_ns == mtime
    p.write_text("stale")
    assert urdf.default_urdf_path(visuals=False).read_text() == urdf.urdf_text(visuals=False)


def test_parses_in_yourdfpy_and_loads_in_viser() -> None:
    # yourdfpy (viser's optional URDF dependency) is not in the venv: reported to the lead
    yourdfpy = pytest.importorskip("yourdfpy")
    import viser
    from viser.extras import ViserUrdf

    path = urdf.default_urdf_path(visuals=True)
    robot = yourdfpy.URDF.load(str(path))
    assert set(robot.actuated_joint_names) == set(m.ALL_JOINT_NAMES)
    assert m.PALM_LINK in robot.link_map
    # the palm at q = 0: 1.306 m flange + 0.05 m palm, straight up
    T = robot.get_transform(m.PALM_LINK, "lbr_iiwa_link_0")
    np.testing.assert_allclose(T[:3, 3], [0, 0, 1.356], atol=1e-9)
    assert len(robot.scene.geometry) > 8  # meshes were found and loaded

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        vu = ViserUrdf(server, urdf_or_path=path)
        vu.update_cfg(np.zeros(len(robot.actuated_joint_names)))
    finally:
        server.stop()
