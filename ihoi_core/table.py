"""The per-frame-and-hand table of a processed sequence, for learning pipelines (Parquet).

One row per (frame, detected hand); a frame without a hand is one row with hand_index -1 and
nulls, so every frame of a sequence is in the table. Geometry is in the camera frame of the image
(metres); angles in radians. The column list is COLUMNS; the joint and keypoint names are in the
Parquet schema's metadata (`ihoi.joint_names`, `ihoi.keypoint_names`). pyarrow is imported only
by the functions that write or read Parquet: the runtime never loads it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ihoi_core.hand_model import ARTICULATION_NAMES, KEYPOINT_NAMES
from ihoi_core.types import PipelineResult

NO_HAND = -1  # hand_index of the row of a frame without a hand
NOT_CHOSEN = 'not chosen'  # object_status of a hand that the hand policy gave no object
JOINTS = len(ARTICULATION_NAMES)  # 45: 15 joints x 3 axis-angle components
KEYPOINTS = len(KEYPOINT_NAMES)  # 21

# name -> (pyarrow type name, list size or 0, description); the table's one declaration.
COLUMNS = {
    'bag': ('string', 0, 'the bag\'s name in the dataset (bags/<bag>/)'),
    'chunk': ('int32', 0, 'the part of the bag (batch task) that made the row, from 0; track '
              'ids are per bag and chunk'),
    'frame': ('int32', 0, 'index of the image message in its bag, from 0'),
    'stamp_ns': ('int64', 0, 'the image header stamp, nanoseconds'),
    'bag_time_ns': ('int64', 0, 'the image\'s receive time in the bag, nanoseconds'),
    'hand_index': ('int16', 0, 'index of the hand in the frame (largest first); -1 = no hand'),
    'track_id': ('int32', 0, 'the hand\'s id over the frames (--tracks); null = no tracks'),
    'side': ('string', 0, "'right' or 'left' (normal, non-mirrored camera); null = no hand"),
    'score': ('float32', 0, 'MediaPipe\'s handedness confidence, 0..1'),
    'joint_angles': ('float32', JOINTS, 'axis-angle per joint, MANO order, radians (names in '
                     'ihoi.joint_names)'),
    'c_T_w': ('float32', 16, 'wrist pose, camera-from-wrist 4x4, row-major, metres'),
    'keypoints_3d': ('float32', KEYPOINTS * 3, 'fitted keypoints (x, y, z) x 21, camera frame, '
                     'metres, MediaPipe order (names in ihoi.keypoint_names)'),
    'keypoints_2d': ('float32', KEYPOINTS * 2, 'detected keypoints (u, v) x 21, pixels'),
    'scale': ('float32', 0, 'hand size factor of the hand model (1.0 = 18.6 cm)'),
    'reprojection_error_px': ('float32', 0, 'mean image distance, fitted vs detected keypoints'),
    'depth_status': ('string', 0, "the frame's depth image: 'none' (no depth topic), 'ok', or "
                     'why it was refused (the frame ran RGB-only)'),
    'depth_used': ('bool_', 0, 'the depth image placed this hand'),
    'object_status': ('string', 0, "'ok', why the hand has no object, or 'not chosen'"),
    'object_mesh': ('string', 0, 'the hand\'s object mesh, relative to the table\'s root; null '
                    '= none'),
    'hand_mesh': ('string', 0, 'the fitted hand mesh, relative to the table\'s root; null = none'),
}


def frame_rows(bag: str, frame: int, stamp_ns: int, bag_time_ns: int,
               result: PipelineResult | None, mesh_folder: str, mesh_format: str,
               chunk: int = 0) -> list[dict]:
    """The rows of one frame; `result` None (a skipped bad frame) gives the no-hand row.

    `mesh_folder`: where this frame's meshes were written (export.write_result_meshes names),
    relative to the table's root; an object or hand mesh column is that folder's file or null.
    """
    base = {'bag': bag, 'chunk': chunk, 'frame': frame, 'stamp_ns': stamp_ns,
            'bag_time_ns': bag_time_ns,
            'depth_status': result.depth_status if result is not None else None}
    hands = result.hands if result is not None else []
    if not hands:
        return [{**base, 'hand_index': NO_HAND}]
    rank_of = {id(item.hand): rank for rank, item in enumerate(result.objects)}
    rows = []
    for index, hand in enumerate(hands):
        rank = rank_of.get(id(hand))
        item = result.objects[rank] if rank is not None else None
        suffix = f'_{rank}' if rank else ''
        rows.append({
            **base, 'hand_index': index, 'track_id': hand.track_id, 'side': hand.handedness,
            'score': hand.score, 'depth_used': hand.depth_used,
            'joint_angles': np.asarray(hand.articulation, np.float32).reshape(-1),
            'c_T_w': np.asarray(hand.c_T_w, np.float32).reshape(-1),
            'keypoints_3d': np.asarray(hand.c_keypoints, np.float32).reshape(-1),
            'keypoints_2d': np.asarray(hand.keypoints_2d, np.float32).reshape(-1),
            'scale': hand.scale, 'reprojection_error_px': hand.reprojection_error_px,
            'object_status': item.status if item is not None else NOT_CHOSEN,
            'object_mesh': (f'{mesh_folder}/object{suffix}.{mesh_format}'
                            if item is not None and item.mesh is not None else None),
            'hand_mesh': (f'{mesh_folder}/hand{suffix}.{mesh_format}'
                          if item is not None else None),
        })
    return rows


def schema():
    """The pyarrow schema of COLUMNS, with the joint and keypoint names as metadata.

    The vectors are variable-size lists of the size COLUMNS gives: Parquet cannot write a null
    fixed-size list (the row of a frame without a hand).
    """
    import pyarrow as pa
    fields = []
    for name, (type_name, size, _) in COLUMNS.items():
        value_type = getattr(pa, type_name)()
        fields.append(pa.field(name, pa.list_(value_type) if size else value_type))
    return pa.schema(fields, metadata={'ihoi.joint_names': json.dumps(ARTICULATION_NAMES),
                                       'ihoi.keypoint_names': json.dumps(KEYPOINT_NAMES)})


def write_table(path: Path, rows: list[dict]) -> None:
    """rows (frame_rows) -> one Parquet file; missing columns are null."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    table_schema = schema()
    columns = {}
    for field in table_schema:
        values = [row.get(field.name) for row in rows]
        columns[field.name] = pa.array(values, type=field.type)
    pq.write_table(pa.table(columns, schema=table_schema), str(path))


def concatenate_tables(paths: list[Path], path: Path) -> int:
    """Write the rows of the Parquet files `paths` (in order) into one file; returns its rows."""
    import pyarrow.parquet as pq
    table_schema = schema()
    rows = 0
    with pq.ParquetWriter(str(path), table_schema) as writer:
        for part in paths:
            table = pq.read_table(str(part), schema=table_schema)
            writer.write_table(table)
            rows += table.num_rows
    return rows
