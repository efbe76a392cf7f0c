"""Writing results to files: meshes as PLY/GLB, results as JSON-ready dicts."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from ihoi_core.hand_model import ARTICULATION_NAMES, KEYPOINT_NAMES
from ihoi_core.types import HandResult, ObjectMesh, PipelineResult


def write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh; the format follows the suffix (.ply, .glb, .obj)."""
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    mesh.export(str(path))


def write_result_meshes(folder: Path, result: PipelineResult, mesh_format: str = 'ply') -> None:
    """hand.<fmt> and object.<fmt> of the chosen hand, then hand_1, object_1, ... of the others
    (hand policy 'all', largest first); an object without a mesh has no file."""
    for rank, item in enumerate(result.objects):
        suffix = f'_{rank}' if rank else ''
        write_mesh(folder / f'hand{suffix}.{mesh_format}', item.hand.c_mesh_vertices,
                   item.hand.mesh_faces)
        if item.mesh is not None:
            write_mesh(folder / f'object{suffix}.{mesh_format}', item.mesh.c_vertices,
                       item.mesh.faces)


def hand_to_dict(hand: HandResult) -> dict:
    return {
        'handedness': hand.handedness,
        'score': round(hand.score, 4),
        'articulation_names': list(ARTICULATION_NAMES),
        'articulation_rad': np.round(hand.articulation.reshape(-1), 5).tolist(),
        'scale': round(hand.scale, 4),
        'c_T_w': np.round(hand.c_T_w, 6).tolist(),
        'keypoint_names': list(KEYPOINT_NAMES),
        'keypoints_2d_px': np.round(hand.keypoints_2d, 2).tolist(),
        'c_keypoints_m': np.round(hand.c_keypoints, 5).tolist(),
        'reprojection_error_px': round(hand.reprojection_error_px, 3),
        'depth_used': bool(hand.depth_used),
    }


def result_to_dict(result: PipelineResult) -> dict:
    """Everything in a result except the meshes, in plain JSON types (frames: see types.py)."""
    intr = result.intrinsics
    mesh = result.object_mesh
    return {
        'intrinsics': {'fx': intr.fx, 'fy': intr.fy, 'cx': intr.cx, 'cy': intr.cy,
                       'width': intr.width, 'height': intr.height},
        'hand': hand_to_dict(result.hand) if result.hand is not None else None,
        'hands': [hand_to_dict(h) for h in result.hands],
        'object_status': result.object_status,
        'object_mesh': _mesh_size(mesh),
        # policy 'all': the other hands' objects; hand_index indexes 'hands'
        'other_objects': [{'hand_index': _index_of(result.hands, obj.hand),
                           'handedness': obj.hand.handedness, 'object_status': obj.status,
                           'object_mesh': _mesh_size(obj.mesh)}
                          for obj in result.other_objects],
        'timings_ms': {k: round(v, 3) for k, v in result.timings_ms.items()},
        'problems': list(result.problems),
        'depth_status': result.depth_status,
    }


def _mesh_size(mesh: ObjectMesh | None) -> dict | None:
    return None if mesh is None else {'vertices': int(len(mesh.c_vertices)),
                                      'faces': int(len(mesh.faces))}


def _index_of(hands: list[HandResult], hand: HandResult) -> int:
    return next(i for i, h in enumerate(hands) if h is hand)
