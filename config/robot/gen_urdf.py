#!/usr/bin/env python3
"""Generate config/robot/dual_arm.urdf: the 14-DOF dual-arm upper body clampd is configured for.

Run from anywhere: `python3 config/robot/gen_urdf.py` rewrites the URDF beside this script.
The URDF is committed; this script is the single source of its numbers.

Geometry (base frame: x forward, y left, z up; origin on the torso's vertical axis):
  - fixed torso, shoulders at y = +-0.22 m, z = 0.45 m;
  - per arm 7 revolute joints: j1 shoulder pitch (y), j2 shoulder roll (x), j3 upper-arm twist (z),
    j4 elbow (y), j5 forearm twist (z), j6 wrist pitch (y), j7 flange roll (z); at q = 0 the arm hangs
    down (-z); upper arm 0.28 m (shoulder centre to elbow), forearm 0.26 m (elbow to wrist centre);
  - a wrist F/T sensor (measurement frame `<arm>_ft_sensor`, z along the tool axis away from the pad)
    and a rectangular pad (`<arm>_pad`, origin at the centre of the contact face, x normal to the face,
    pointing out of the pad towards the clamped object); the pad's mass is on the tool side of the sensor.
Mirror symmetry: the right arm is the reflection of the left in the x-z plane. Joint axes are reflected as
pseudo-vectors, (ax, ay, az) -> (-ax, ay, -az), so equal joint angles give mirrored postures and both arms
share one set of limits (joint 6 upper limit 0.8 rad, as in the paper's simulation).
"""
import math
import os

# name, parent-origin xyz (left arm), axis (left arm), lower, upper, velocity, effort
JOINTS = [
    ("j1", (0.0, 0.22, 0.45), (0, 1, 0), -2.9, 2.9, 1.5, 80.0),
    ("j2", (0.0, 0.06, 0.0), (1, 0, 0), -0.5, 2.5, 1.5, 80.0),
    ("j3", (0.0, 0.0, -0.06), (0, 0, 1), -2.9, 2.9, 1.8, 50.0),
    ("j4", (0.0, 0.0, -0.22), (0, 1, 0), -2.6, 0.1, 1.8, 50.0),
    ("j5", (0.0, 0.0, -0.13), (0, 0, 1), -2.9, 2.9, 2.2, 20.0),
    ("j6", (0.0, 0.0, -0.13), (0, 1, 0), -1.9, 0.8, 2.2, 20.0),
    ("j7", (0.0, 0.0, -0.05), (0, 0, 1), -2.9, 2.9, 2.6, 10.0),
]
# link after joint k: mass (kg), cylinder radius (m), length (m), centre of mass z offset (m)
LINKS = [
    (1.3, 0.055, 0.10, 0.0),
    (1.1, 0.050, 0.10, -0.02),
    (2.2, 0.045, 0.22, -0.11),
    (1.5, 0.040, 0.13, -0.065),
    (1.0, 0.035, 0.13, -0.07),
    (0.6, 0.035, 0.05, -0.02),
    (0.35, 0.035, 0.02, -0.01),
]
SENSOR_OFFSET = 0.035  # flange to sensor measurement frame (sensor body, arm side, mass in link 7)
SENSOR_BODY_MASS = 0.25
PAD_THICKNESS = 0.02  # measurement frame to contact face
PAD_MASS = 0.15
PAD_SIZE = 0.045  # square pad side, m (the controller takes delta_y, delta_z from config)


def cyl_inertia(m, r, h):
    ixx = m * (3 * r * r + h * h) / 12.0
    return ixx, ixx, m * r * r / 2.0


def box_inertia(m, a, b, c):
    return m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0


def fmt(v):
    return " ".join(f"{x:.6g}" for x in v)


def inertial(m, com, ixx, iyy, izz):
    return (
        f'    <inertial>\n      <origin xyz="{fmt(com)}" rpy="0 0 0"/>\n      <mass value="{m:.6g}"/>\n'
        f'      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>\n'
        f"    </inertial>\n"
    )


def arm(side):
    s = 1.0 if side == "left" else -1.0
    out = []
    parent = "torso"
    for k, ((jn, xyz, axis, lo, hi, vel, eff), (m, r, h, cz)) in enumerate(zip(JOINTS, LINKS)):
        link = f"{side}_link{k + 1}"
        ax = axis if s > 0 else (-axis[0], axis[1], -axis[2])
        org = (xyz[0], s * xyz[1], xyz[2])
        out.append(
            f'  <joint name="{side}_{jn}" type="revolute">\n    <parent link="{parent}"/>\n'
            f'    <child link="{link}"/>\n    <origin xyz="{fmt(org)}" rpy="0 0 0"/>\n'
            f'    <axis xyz="{fmt(ax)}"/>\n'
            f'    <limit lower="{lo}" upper="{hi}" velocity="{vel}" effort="{eff}"/>\n  </joint>\n'
        )
        if k == 6:
            # link 7 carries the flange and the sensor body up to the measurement frame
            m7 = m + SENSOR_BODY_MASS
            cz7 = (m * cz + SENSOR_BODY_MASS * (-SENSOR_OFFSET / 2)) / m7
            ixx, iyy, izz = cyl_inertia(m7, r, h + SENSOR_OFFSET)
            out.append(f'  <link name="{link}">\n{inertial(m7, (0, 0, cz7), ixx, iyy, izz)}  </link>\n')
        else:
            ixx, iyy, izz = cyl_inertia(m, r, h)
            out.append(f'  <link name="{link}">\n{inertial(m, (0, 0, cz), ixx, iyy, izz)}  </link>\n')
        parent = link
    # F/T sensor measurement frame: massless frame link, same orientation as the flange
    out.append(
        f'  <joint name="{side}_ft_mount" type="fixed">\n    <parent link="{parent}"/>\n'
        f'    <child link="{side}_ft_sensor"/>\n    <origin xyz="0 0 {-SENSOR_OFFSET}" rpy="0 0 0"/>\n  </joint>\n'
        f'  <link name="{side}_ft_sensor"/>\n'
    )
    # pad: frame at the centre of the contact face; x = -z of the flange (out of the tool)
    ixx, iyy, izz = box_inertia(PAD_MASS, PAD_THICKNESS, PAD_SIZE, PAD_SIZE)
    out.append(
        f'  <joint name="{side}_pad_mount" type="fixed">\n    <parent link="{side}_ft_sensor"/>\n'
        f'    <child link="{side}_pad"/>\n'
        f'    <origin xyz="0 0 {-PAD_THICKNESS}" rpy="0 {math.pi / 2:.9f} 0"/>\n  </joint>\n'
        f'  <link name="{side}_pad">\n{inertial(PAD_MASS, (-PAD_THICKNESS / 2, 0, 0), ixx, iyy, izz)}  </link>\n'
    )
    return "".join(out)


def main():
    ixx, iyy, izz = box_inertia(18.0, 0.25, 0.40, 0.55)
    text = (
        '<?xml version="1.0"?>\n<!-- Generated by config/robot/gen_urdf.py: edit the script, not this file. -->\n'
        '<robot name="clampd_dual_arm">\n'
        f'  <link name="torso">\n{inertial(18.0, (0, 0, 0.25), ixx, iyy, izz)}  </link>\n'
        + arm("left")
        + arm("right")
        + "</robot>\n"
    )
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "dual_arm.urdf")
    with open(path, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
