"""Simulation displacement, the physical-plausibility metric of prior work (Tzionas et al. 2016,
Hasson et al. 2019): hold the hand fixed, let the reconstructed object move under gravity for a
fixed time, and report how far its centre of mass travels. A stable grasp barely moves it;
an object that the hand does not touch falls; one that intersects the hand is pushed out.

Setup (pybullet, headless, one fresh physics client per call, all in the camera frame, metres),
with the parameters of Hasson et al.'s released simulation (obman_train, simulate.py):
- hand: a static body (mass 0) whose collision shape is the posed hand mesh as a concave
  triangle mesh; friction FRICTION, restitution 0;
- object: a dynamic body of MASS_KG, friction FRICTION, restitution OBJECT_RESTITUTION, whose
  collision shape is the convex hull of the predicted mesh (prior work uses a V-HACD convex
  decomposition; the hull fills concavities such as a mug's handle); its centre of mass is the
  hull's centroid;
- gravity GRAVITY_M_S2 along the camera's +y axis (image down, a level camera);
- STEPS steps of TIME_STEP_S (0.146 s), SOLVER_ITERATIONS solver iterations; the result is
  |c(end) - c(0)| in mm. Free fall over that time is FREE_FALL_MM (107 mm), the ceiling of an
  object that the hand does not hold.
The outcome is chaotic where the object rests on several contacts: compare runs paired per
sample, over hundreds of samples, made by the same code and torch thread count.
docs/experiments/refinement.md records why these settings and what the metric rewards.
"""
from __future__ import annotations

import numpy as np

MASS_KG = 1.0
GRAVITY_M_S2 = 9.8
FRICTION = 3.0
OBJECT_RESTITUTION = 0.5
TIME_STEP_S = 1.0 / 240.0
STEPS = 35
SOLVER_ITERATIONS = 150
# Semi-implicit Euler: v_k = k g dt, x_n = sum_k v_k dt = g dt^2 n (n + 1) / 2.
FREE_FALL_MM = 1000.0 * GRAVITY_M_S2 * TIME_STEP_S ** 2 * STEPS * (STEPS + 1) / 2


def simulation_displacement_mm(hand_c_verts: np.ndarray, hand_faces: np.ndarray,
                               object_c_verts: np.ndarray, object_faces: np.ndarray) -> float:
    """Displacement (mm) of the object's centre after STEPS steps of gravity, the hand fixed.

    hand_c_verts (V, 3), hand_faces (F, 3), object_c_verts (U, 3), object_faces (G, 3):
    camera-frame metres. NaN if the object mesh has no volume.
    """
    moved = simulate_object(hand_c_verts, hand_faces, object_c_verts, object_faces)
    return float('nan') if moved is None else moved[0]


def simulate_object(hand_c_verts: np.ndarray, hand_faces: np.ndarray, object_c_verts: np.ndarray,
                    object_faces: np.ndarray) -> tuple[float, np.ndarray] | None:
    """The simulation of simulation_displacement_mm: (displacement mm, c_T_c) where the 4x4
    c_T_c moves the object's vertices from their start to where the object ended; None if the
    object mesh has no volume."""
    import pybullet as pb
    import trimesh

    hull = trimesh.Trimesh(np.asarray(object_c_verts, np.float64),
                           np.asarray(object_faces, np.int64), process=False).convex_hull
    if hull.volume <= 0.0:
        return None
    centre = np.asarray(hull.center_mass, np.float64)
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0.0, GRAVITY_M_S2, 0.0, physicsClientId=client)
        pb.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP_S,
                                     numSolverIterations=SOLVER_ITERATIONS,
                                     physicsClientId=client)
        hand_shape = pb.createCollisionShape(
            pb.GEOM_MESH, vertices=np.asarray(hand_c_verts, np.float64).tolist(),
            indices=np.asarray(hand_faces, np.int64).ravel().tolist(),
            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
        hand = pb.createMultiBody(0.0, hand_shape, physicsClientId=client)
        object_shape = pb.createCollisionShape(
            pb.GEOM_MESH, vertices=(hull.vertices - centre).tolist(), physicsClientId=client)
        body = pb.createMultiBody(MASS_KG, object_shape, basePosition=centre.tolist(),
                                  physicsClientId=client)
        pb.changeDynamics(hand, -1, lateralFriction=FRICTION, restitution=0.0,
                          physicsClientId=client)
        pb.changeDynamics(body, -1, lateralFriction=FRICTION, restitution=OBJECT_RESTITUTION,
                          physicsClientId=client)
        for _ in range(STEPS):
            pb.stepSimulation(physicsClientId=client)
        end, quaternion = pb.getBasePositionAndOrientation(body, physicsClientId=client)
        rotation = np.asarray(pb.getMatrixFromQuaternion(quaternion), np.float64).reshape(3, 3)
    finally:
        pb.disconnect(client)
    end = np.asarray(end, np.float64)
    c_T_c = np.eye(4)  # start vertex v -> R (v - centre) + end
    c_T_c[:3, :3] = rotation
    c_T_c[:3, 3] = end - rotation @ centre
    return float(np.linalg.norm(end - centre) * 1000.0), c_T_c
