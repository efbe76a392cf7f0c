"""The articulation-conditioned implicit SDF model of the held object (issue 4).

config: typed configs; crop: the hand crop and its camera; encoder: image feature pyramid;
articulation: per-point hand encodings; decoder: the SDF MLP; network: the nn.Module;
meshing: coarse-to-fine marching cubes; dataset/train: training; object_model: the ObjectModel;
metrics/evaluate: evaluation; cli: `ihoi train` and `ihoi eval`.
"""
