"""The object network at inference: the articulation-conditioned implicit SDF of the held object.

config: typed configs; crop and hand_view: the hand's crop, pose and right-hand view; encoder:
image feature pyramid; articulation: per-point hand encodings; decoder: the SDF MLP; network: the
nn.Module; folded_query: its query at inference with the affine inputs folded; checkpoint: loading
weights; meshing: coarse-to-fine marching cubes; object_model: the pipeline's ObjectModel.
Training is in ihoi_core.training, evaluation in ihoi_core.evaluation.
"""
from pathlib import Path

SHIPPED_WEIGHTS = Path(__file__).parents[1] / 'weights' / 'ihoi_sdf.pt'
SHIPPED_RGBD_WEIGHTS = SHIPPED_WEIGHTS.with_name('ihoi_sdf_rgbd.pt')  # reads the depth too
