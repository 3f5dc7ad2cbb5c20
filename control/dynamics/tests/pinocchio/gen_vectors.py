#!/usr/bin/env python3
"""Reference vectors from Pinocchio for the `dynamics` crate's cross-check test.

Loads config/robot/dual_arm.urdf with a fixed base (no free-flyer), draws seeded random states
(q uniform within the limits, q̇, q̈) and writes tests/pinocchio/vectors.json with, per state:
poses, geometric Jacobians, velocities and classical accelerations of the pad and sensor frames
(LOCAL_WORLD_ALIGNED, reordered to [angular; linear]), RNEA, CRBA mass matrix, G, C q̇ (= nonLinearEffects − G) and Cᵀ q̇ (from
computeCoriolisMatrix). Joint vectors are in the crate's order (joint names listed in the file),
which the script maps by name onto Pinocchio's.

    pip install pin   # Pinocchio 4.x
    python3 control/dynamics/tests/pinocchio/gen_vectors.py
"""
import json
import os

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.normpath(os.path.join(HERE, "..", "..", "..", ".."))
URDF = os.path.join(REPO, "config", "robot", "dual_arm.urdf")
OUT = os.path.join(HERE, "vectors.json")
JOINTS = [f"{arm}_j{k}" for arm in ("left", "right") for k in range(1, 8)]
FRAMES = ["left_pad", "left_ft_sensor", "right_pad", "right_ft_sensor"]
SEED = 20261214
STATES = 20


def main():
    model = pin.buildModelFromUrdf(URDF)  # fixed base: the root link `torso` is the universe
    assert model.nq == model.nv == len(JOINTS), (model.nq, model.nv)
    assert model.joints[1].shortname().startswith("JointModelR"), "root must be fixed (no free-flyer)"
    data = model.createData()
    # idx[i]: Pinocchio's q index of the crate's joint i
    idx = np.array([model.joints[model.getJointId(n)].idx_q for n in JOINTS])
    assert sorted(idx) == list(range(len(JOINTS)))

    def to_pin(x):
        y = np.zeros(model.nv)
        y[idx] = x
        return y

    def from_pin_vec(y):
        return np.asarray(y)[idx]

    def from_pin_cols(m):
        return np.asarray(m)[:, idx]

    lower = from_pin_vec(model.lowerPositionLimit)
    upper = from_pin_vec(model.upperPositionLimit)
    rng = np.random.default_rng(SEED)
    states = []
    for _ in range(STATES):
        q = rng.uniform(lower, upper)
        qd = rng.uniform(-2.0, 2.0, len(JOINTS))
        qdd = rng.uniform(-5.0, 5.0, len(JOINTS))
        qp, qdp, qddp = to_pin(q), to_pin(qd), to_pin(qdd)

        pin.forwardKinematics(model, data, qp, qdp, qddp)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, qp)
        frames = {}
        for name in FRAMES:
            fid = model.getFrameId(name)
            pose = data.oMf[fid]
            j = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)  # [linear; angular]
            j = np.vstack([j[3:6], j[0:3]])  # -> [angular; linear]
            vel = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            frames[name] = {
                "rotation": pose.rotation.tolist(),
                "translation": pose.translation.tolist(),
                "jacobian": from_pin_cols(j).tolist(),
                "velocity": np.concatenate([vel.angular, vel.linear]).tolist(),
                "classical_acceleration": np.concatenate([acc.angular, acc.linear]).tolist(),
            }

        tau = from_pin_vec(pin.rnea(model, data, qp, qdp, qddp))
        m = pin.crba(model, data, qp)
        m = np.triu(m) + np.triu(m, 1).T  # Pinocchio fills the upper triangle
        m = np.asarray(m)[np.ix_(idx, idx)]
        g = from_pin_vec(pin.computeGeneralizedGravity(model, data, qp))
        nle = from_pin_vec(pin.nonLinearEffects(model, data, qp, qdp))
        c = pin.computeCoriolisMatrix(model, data, qp, qdp)
        ct_qd = from_pin_vec(np.asarray(c).T @ qdp)
        c_qd_matrix = from_pin_vec(np.asarray(c) @ qdp)
        assert np.allclose(c_qd_matrix, nle - g, atol=1e-10), "C q̇ from the matrix and from NLE differ"
        states.append(
            {
                "q": q.tolist(),
                "qd": qd.tolist(),
                "qdd": qdd.tolist(),
                "frames": frames,
                "rnea": tau.tolist(),
                "mass_matrix": m.tolist(),
                "gravity": g.tolist(),
                "coriolis": (nle - g).tolist(),
                "coriolis_transpose_qd": ct_qd.tolist(),
            }
        )
    out = {
        "generator": "control/dynamics/tests/pinocchio/gen_vectors.py",
        "pinocchio_version": pin.__version__,
        "urdf": "config/robot/dual_arm.urdf",
        "seed": SEED,
        "gravity": np.asarray(model.gravity.linear).tolist(),
        "joint_names": JOINTS,
        "states": states,
    }
    with open(OUT, "w") as f:
        json.dump(out, f, separators=(",", ":"))
        f.write("\n")


if __name__ == "__main__":
    main()
