"""Robot specifications and the instrumented URDF built from ``pybullet_data``.

Each robot is the ``pybullet_data`` model with the gripper removed and the paper's tool added
(IMU paper, Fig. 3): an IMU housing on the flange and a 50 mm steel sphere on a short holder. The
same URDF text feeds PyBullet (written to a cache file next to nothing else, mesh paths made
absolute) and Pinocchio (from the string), so the two see identical kinematics and inertia.

The ``pybullet_data`` Panda gives every link the placeholder inertia 0.1 kg m^2 (a 0.2 kg wrist link
as heavy to turn as a 1 m bar): for the Panda the link inertias and centres of mass are recomputed
from the collision meshes, at uniform density and the URDF's link masses.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from envs.validate import check_choice

__all__ = [
    "ROBOTS",
    "ROBOT_NAMES",
    "RobotSpec",
    "ToolGeometry",
    "build_urdf",
    "check_robot",
    "mesh_inertia",
    "tool_down_rotation",
    "urdf_path",
]


@dataclass(frozen=True, kw_only=True)
class ToolGeometry:
    """The paper's tool: IMU housing between flange and a steel sphere (Fig. 3).

    Distances are along the flange z axis, from the flange.
    """

    imu_offset_m: float = 0.0075  # IMU die at the middle of a 15 mm housing [R]
    imu_mass_kg: float = 0.08  # aluminium housing + PCB [R]
    sphere_center_offset_m: float = 0.080  # 15 mm housing + 40 mm holder + 25 mm radius [R]
    sphere_radius_m: float = 0.025  # 50 mm sphere, IMU paper Sec. IV
    sphere_mass_kg: float = 0.564  # 0.514 kg steel sphere (docs/physics.md section 2) + 0.05 kg holder [R]


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    """A robot arm of the environments.

    Attributes:
        name: key in :data:`ROBOTS`.
        urdf: path inside ``pybullet_data``.
        joint_names: the 7 actuated joints, base to flange.
        flange_link: link the tool is mounted on.
        drop_links: links removed from the URDF (the gripper).
        seed_q: joint configuration that seeds inverse kinematics (flange pointing down).
        effort_limits_nm: joint torque limits.
        stiffness_nm_per_rad: joint impedance gains of the controller.
        joint_elasticity_nm_per_rad: joint (gear + torque sensor) stiffness of the structural modes.
        gear_ratio: harmonic-drive ratio, for drive vibration.
        locations_m: impact locations (tool touching point) in the base frame.
        inertia_from_meshes: recompute link inertias from the collision meshes.
        tool_yaw_rad: yaw of the tool-down orientation, chosen to keep the last joint mid-range.
    """

    name: str
    urdf: str
    joint_names: tuple[str, ...]
    flange_link: str
    drop_links: tuple[str, ...]
    seed_q: tuple[float, ...]
    effort_limits_nm: tuple[float, ...]
    stiffness_nm_per_rad: tuple[float, ...]
    joint_elasticity_nm_per_rad: tuple[float, ...]
    gear_ratio: float
    locations_m: dict[str, tuple[float, float, float]]
    inertia_from_meshes: bool = False
    tool_yaw_rad: float = 0.0
    tool: ToolGeometry = ToolGeometry()

    @property
    def dof(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)


ROBOTS: dict[str, RobotSpec] = {
    "panda": RobotSpec(
        name="panda",
        urdf="franka_panda/panda.urdf",
        joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)),
        flange_link="panda_link8",
        drop_links=("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_grasptarget"),
        seed_q=(0.0, 0.1, 0.0, -2.3, 0.0, 2.4, 0.785),
        effort_limits_nm=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),  # URDF / Franka datasheet
        stiffness_nm_per_rad=(600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0),  # libfranka example
        joint_elasticity_nm_per_rad=(1.5e4, 1.5e4, 1.0e4, 1.0e4, 3.0e3, 3.0e3, 2.0e3),  # docs/physics.md section 3 [R]
        gear_ratio=100.0,  # harmonic drive class [R]
        # IMU paper Sec. III-A, ISO 9283 cube: C2 = [498, 0, 252] mm, C3 = [498, 0, 452] mm.
        locations_m={"C2": (0.498, 0.0, 0.252), "C3": (0.498, 0.0, 0.452)},
        inertia_from_meshes=True,
    ),
    "iiwa": RobotSpec(
        name="iiwa",
        urdf="kuka_iiwa/model.urdf",
        joint_names=tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8)),
        flange_link="lbr_iiwa_link_7",
        drop_links=(),
        seed_q=(0.0, 0.5, 0.0, -1.6, 0.0, 1.0, 0.0),
        effort_limits_nm=(320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0),  # LBR iiwa 14 datasheet
        stiffness_nm_per_rad=(800.0, 800.0, 600.0, 600.0, 250.0, 150.0, 50.0),  # [R]
        joint_elasticity_nm_per_rad=(2.0e4, 2.0e4, 1.5e4, 1.5e4, 5.0e3, 4.0e3, 3.0e3),  # docs/physics.md section 3 [R]
        gear_ratio=160.0,  # [R]
        # The Panda's C2/C3 cube shifted to the iiwa's shoulder height (0.36 m vs 0.333 m) [D].
        locations_m={"C2": (0.55, 0.0, 0.28), "C3": (0.55, 0.0, 0.48)},
        tool_yaw_rad=3.141592653589793,  # keeps joint 7 mid-range with the tool pointing down
    ),
    # The modal paper's 6-DOF arm (ModalTest-v0): the UFactory xArm6 of pybullet_data stands in for the STR6-05.
    "xarm6": RobotSpec(
        name="xarm6",
        urdf="xarm/xarm6_robot.urdf",
        joint_names=tuple(f"joint{i}" for i in range(1, 7)),
        flange_link="link6",
        drop_links=(),
        seed_q=(0.0, -0.3, -1.0, 0.0, 1.3, 0.0),  # tool down in front of the base [D]
        effort_limits_nm=(50.0, 50.0, 32.0, 32.0, 32.0, 20.0),  # the URDF's effort limits
        stiffness_nm_per_rad=(600.0, 600.0, 400.0, 250.0, 150.0, 50.0),  # the iiwa's ladder, scaled to the efforts [D]
        # Harmonic Drive CSF-20/-17/-14 K2-K3 torsional stiffness (catalogue, 1.1-2.5e4, 0.8-1.3e4, 0.5 e4 Nm/rad) [R]
        joint_elasticity_nm_per_rad=(2.0e4, 2.0e4, 1.2e4, 5.0e3, 5.0e3, 5.0e3),
        gear_ratio=100.0,  # harmonic drive class [R]
        locations_m={"C2": (0.40, 0.0, 0.20), "C3": (0.40, 0.0, 0.40)},  # the C2/C3 cube at the xArm6's reach [D]
        inertia_from_meshes=True,  # the URDF's link2/link3 tensors break the triangle inequality (PyBullet zeroes them)
    ),
}

ROBOT_NAMES: tuple[str, ...] = tuple(ROBOTS)


def check_robot(name: str) -> RobotSpec:
    """The spec of robot ``name``; a ValueError names the allowed robots."""
    return ROBOTS[check_choice("robot", name, ROBOT_NAMES)]


def _data_path() -> Path:
    import pybullet_data  # local: importing envs must not pull PyBullet in

    return Path(pybullet_data.getDataPath())


def _obj_mesh(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            vertices.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
            faces.extend([idx[0], idx[i], idx[i + 1]] for i in range(1, len(idx) - 1))
    return np.asarray(vertices), np.asarray(faces)


def mesh_inertia(path: Path, mass_kg: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre of mass (3,) and inertia about it (3, 3) of a closed mesh of uniform density.

    Signed-tetrahedron integration over the triangles (each tetrahedron spans the origin).
    """
    v, f = _obj_mesh(path)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol6 = np.einsum("ij,ij->i", a, np.cross(b, c))
    volume = vol6.sum() / 6.0
    if not volume > 0.0:
        raise ValueError(f"mesh {path} is not a closed outward-oriented surface (volume {volume})")
    com = (vol6[:, None] * (a + b + c)).sum(axis=0) / (4.0 * vol6.sum())
    # Second moments of each tetrahedron (origin, a, b, c): (vol/20) * (sum x_i x_j + (sum x)(sum x)).
    s = a + b + c
    outer = (
        np.einsum("ni,nj->nij", a, a)
        + np.einsum("ni,nj->nij", b, b)
        + np.einsum("ni,nj->nij", c, c)
        + np.einsum("ni,nj->nij", s, s)
    )
    second = (vol6[:, None, None] / 6.0 / 20.0 * outer).sum(axis=0)
    density = mass_kg / volume
    second_about_com = density * second - mass_kg * np.outer(com, com)
    inertia = np.trace(second_about_com) * np.eye(3) - second_about_com
    return com, inertia


def _fmt(x: float) -> str:
    return f"{x:.9g}"


def _add_link(
    root: ET.Element,
    name: str,
    mass: float,
    inertia_diag: tuple[float, float, float],
    geometry: ET.Element | None,
    rgba: str,
) -> None:
    link = ET.SubElement(root, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_fmt(mass))
    ixx, iyy, izz = inertia_diag
    ET.SubElement(inertial, "inertia", ixx=_fmt(ixx), iyy=_fmt(iyy), izz=_fmt(izz), ixy="0", ixz="0", iyz="0")
    if geometry is not None:
        for tag in ("visual", "collision"):
            el = ET.SubElement(link, tag)
            ET.SubElement(el, "origin", xyz="0 0 0", rpy="0 0 0")
            el.append(geometry)
            if tag == "visual":
                mat = ET.SubElement(el, "material", name=f"{name}_mat")
                ET.SubElement(mat, "color", rgba=rgba)


def _add_fixed_joint(root: ET.Element, name: str, parent: str, child: str, z: float) -> None:
    joint = ET.SubElement(root, "joint", name=name, type="fixed")
    ET.SubElement(joint, "origin", xyz=f"0 0 {_fmt(z)}", rpy="0 0 0")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)


def build_urdf(spec: RobotSpec) -> str:
    """The instrumented URDF text of ``spec``: gripper removed, IMU and sphere added.

    Links added: ``imu_link`` (the sensor frame, origin at the IMU die, axes as the flange) and
    ``tool_sphere`` (origin at the sphere centre).
    """
    src = _data_path() / spec.urdf
    root = ET.fromstring(src.read_text())
    for el in list(root):
        if el.tag == "link" and el.get("name") in spec.drop_links:
            root.remove(el)
        elif el.tag == "joint" and el.find("child").get("link") in spec.drop_links:
            root.remove(el)
    for mesh in root.iter("mesh"):
        fname = mesh.get("filename", "").removeprefix("package://")
        if not os.path.isabs(fname):
            mesh.set("filename", str((src.parent / fname).resolve()))
    if spec.inertia_from_meshes:
        for link in root.findall("link"):
            inertial, coll = link.find("inertial"), link.find("collision/geometry/mesh")
            if inertial is None:
                continue
            mass = float(inertial.find("mass").get("value"))
            if mass <= 0.0:  # a massless frame link (panda_link8) keeps no placeholder inertia
                for key in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
                    inertial.find("inertia").set(key, "0")
                continue
            if coll is None:
                continue
            com, inertia = mesh_inertia(Path(coll.get("filename")), mass)
            inertial.find("origin").set("xyz", " ".join(_fmt(x) for x in com))
            inertial.find("origin").set("rpy", "0 0 0")
            el = inertial.find("inertia")
            for key, (i, j) in {
                "ixx": (0, 0),
                "iyy": (1, 1),
                "izz": (2, 2),
                "ixy": (0, 1),
                "ixz": (0, 2),
                "iyz": (1, 2),
            }.items():
                el.set(key, _fmt(inertia[i, j]))
    tool = spec.tool
    box = ET.Element("geometry")
    ET.SubElement(box, "box", size="0.05 0.05 0.015")
    m, (w, d, h) = tool.imu_mass_kg, (0.05, 0.05, 0.015)
    _add_link(
        root,
        "imu_link",
        m,
        (m * (d * d + h * h) / 12, m * (w * w + h * h) / 12, m * (w * w + d * d) / 12),
        box,
        "0.1 0.1 0.1 1",
    )
    sphere = ET.Element("geometry")
    ET.SubElement(sphere, "sphere", radius=_fmt(tool.sphere_radius_m))
    i_s = 0.4 * tool.sphere_mass_kg * tool.sphere_radius_m**2
    _add_link(root, "tool_sphere", tool.sphere_mass_kg, (i_s, i_s, i_s), sphere, "0.8 0.8 0.85 1")
    _add_fixed_joint(root, "imu_mount", spec.flange_link, "imu_link", tool.imu_offset_m)
    _add_fixed_joint(root, "tool_mount", "imu_link", "tool_sphere", tool.sphere_center_offset_m - tool.imu_offset_m)
    return ET.tostring(root, encoding="unicode")


def urdf_path(spec: RobotSpec) -> tuple[str, str]:
    """``(urdf_text, path)``: the URDF of ``spec`` and a cache file holding it (written atomically)."""
    text = build_urdf(spec)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"impactgym-{spec.name}-{digest}.urdf"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".urdf.tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return text, str(path)


def tool_down_rotation(yaw_rad: float = 0.0) -> NDArray[np.float64]:
    """Rotation (world from tool) with the tool's z axis pointing down: ``rot_x(pi) rot_z(yaw)``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.diag([1.0, -1.0, -1.0]) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
