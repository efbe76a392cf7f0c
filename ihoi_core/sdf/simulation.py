"""Simulation displacement, the physical-plausibility metric of prior work (Tzionas et al. 2016,
Hasson et al. 2019): hold the hand fixed, let the reconstructed object move under gravity for a
fixed time, and report how far its centre of mass travels. A stable grasp barely moves it;
an object that the hand does not touch falls; one that intersects the hand is pushed out.

Setup (pybullet, headless, one fresh physics client per call, all in the camera frame, metres):
- hand: a static body (mass 0) whose collision shape is the posed hand mesh as a concave
  triangle mesh;
- object: a dynamic body, the convex hull of the predicted mesh (pybullet collides moving
  meshes as convex hulls, as prior work's convex decompositions approximate), density
  DENSITY_KG_M3, so the mass follows the hull's volume; its centre of mass is the hull's centroid;
- gravity GRAVITY_M_S2 along the camera's +y axis (image down, a level camera);
- lateral friction FRICTION for both bodies, no restitution;
- time step TIME_STEP_S for DURATION_S; the result is |c(t_end) - c(0)| in mm.
Free fall for 1 s moves an object 4.9 m, so means are dominated by the dropped objects; report
medians beside them.
"""
from __future__ import annotations

import numpy as np

DENSITY_KG_M3 = 500.0
GRAVITY_M_S2 = 9.81
FRICTION = 0.8
TIME_STEP_S = 1.0 / 240.0
DURATION_S = 1.0
MIN_MASS_KG = 1e-3


def simulation_displacement_mm(hand_c_verts: np.ndarray, hand_faces: np.ndarray,
                               object_c_verts: np.ndarray, object_faces: np.ndarray) -> float:
    """Displacement (mm) of the object's centre after DURATION_S of gravity, the hand fixed.

    hand_c_verts (V, 3), hand_faces (F, 3), object_c_verts (U, 3), object_faces (G, 3):
    camera-frame metres. NaN if the object mesh has no volume.
    """
    import pybullet as pb
    import trimesh

    hull = trimesh.Trimesh(np.asarray(object_c_verts, np.float64),
                           np.asarray(object_faces, np.int64), process=False).convex_hull
    if hull.volume <= 0.0:
        return float('nan')
    centre = np.asarray(hull.center_mass, np.float64)
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0.0, GRAVITY_M_S2, 0.0, physicsClientId=client)
        pb.setTimeStep(TIME_STEP_S, physicsClientId=client)
        hand_shape = pb.createCollisionShape(
            pb.GEOM_MESH, vertices=np.asarray(hand_c_verts, np.float64).tolist(),
            indices=np.asarray(hand_faces, np.int64).ravel().tolist(),
            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
        hand = pb.createMultiBody(0.0, hand_shape, physicsClientId=client)
        object_shape = pb.createCollisionShape(
            pb.GEOM_MESH, vertices=(hull.vertices - centre).tolist(), physicsClientId=client)
        mass = max(DENSITY_KG_M3 * float(hull.volume), MIN_MASS_KG)
        body = pb.createMultiBody(mass, object_shape, basePosition=centre.tolist(),
                                  physicsClientId=client)
        for b in (hand, body):
            pb.changeDynamics(b, -1, lateralFriction=FRICTION, restitution=0.0,
                              physicsClientId=client)
        for _ in range(int(round(DURATION_S / TIME_STEP_S))):
            pb.stepSimulation(physicsClientId=client)
        end, _ = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    finally:
        pb.disconnect(client)
    return float(np.linalg.norm(np.asarray(end) - centre) * 1000.0)
