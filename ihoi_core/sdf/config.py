"""Typed configs of the SDF model, its training and its inference (one dataclass per component).

Sizes fit the training budget on 2 CPU cores (ihoi_core/weights/MODEL_CARD.md); the inference
defaults were chosen by the runs in docs/experiments/meshing.md.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

CONDITIONINGS = ('joints', 'none', 'raw_pose')


@dataclass(frozen=True)
class EncoderConfig:
    """The image encoder: a small ResNet feature pyramid on the square hand crop."""

    crop_size: int = 128  # side of the square hand crop fed to the encoder, pixels
    # Large enough that little of a held object's surface falls outside the crop.
    crop_scale: float = 2.0  # crop side / longer side of the hand keypoints' bounding box
    stem_channels: int = 32  # channels of the stride-2 stem convolution
    stage_channels: tuple[int, ...] = (32, 64, 128, 256)  # one residual stage per pyramid level
    blocks_per_stage: int = 1  # basic residual blocks per stage (2 = ResNet-18 layout)
    pixel_dim: int = 16  # channels of each pyramid level after its 1x1 projection
    global_dim: int = 64  # size of the global (pooled) image feature


@dataclass(frozen=True)
class DecoderConfig:
    """The DeepSDF-style point MLP."""

    hidden: int = 96  # width of every hidden layer
    layers: int = 6  # number of hidden layers
    skip_layer: int = 3  # hidden layer that re-reads the per-point input (DeepSDF skip)
    activation: str = 'relu'  # 'relu' or 'softplus' (beta 100, smoother gradients)


@dataclass(frozen=True)
class ModelConfig:
    """The whole network: encoder, per-point hand encoding and decoder."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    conditioning: str = 'joints'  # 'joints' (ours), 'none' (PIFu-like), 'raw_pose' (45 params)
    point_frequencies: int = 6  # positional-encoding octaves of the normalized-frame point
    joint_frequencies: int = 1  # positional-encoding octaves of the 15 joint-frame coordinates
    # An aligned depth image as a second input (network.py): two crop channels for the encoder
    # and, per point, its depth behind the observed surface. Off: the RGB-only network.
    depth_inputs: bool = False
    depth_clamp: float = 1.0  # clamp of both depth inputs, normalized units (x 0.12 m)

    def __post_init__(self):
        if self.conditioning not in CONDITIONINGS:
            raise ValueError(f'conditioning must be one of {CONDITIONINGS}, '
                             f'got {self.conditioning!r}')

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> 'ModelConfig':
        enc = dict(data.get('encoder', {}))
        if 'stage_channels' in enc:
            enc['stage_channels'] = tuple(enc['stage_channels'])
        rest = {k: v for k, v in data.items() if k not in ('encoder', 'decoder')}
        return cls(EncoderConfig(**enc), DecoderConfig(**data.get('decoder', {})), **rest)


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time perturbations of the conditioning hand, the crop and the colours."""

    mp_pose_probability: float = 0.5  # use the MediaPipe-fitted pose where the sample has one
    # RGB models: the object of a MediaPipe-posed sample is scaled about the camera by the fit's
    # wrist depth over the true one, as the fit is: one image cannot tell the two apart.
    scale_mp_targets: bool = False
    # Depth models: a MediaPipe-posed sample's fit is scaled about the camera to the true wrist's
    # distance (times 1 + N(0, sigma)), as the depth placement puts it at run time.
    place_mp_by_depth: bool = False
    placement_sigma: float = 0.025  # relative distance error of the run-time depth placement
    articulation_sigma_rad: float = 0.08  # Gaussian noise on each true articulation parameter
    rotation_sigma_rad: float = 0.05  # Gaussian noise on the wrist rotation (axis-angle, per axis)
    translation_sigma_m: tuple[float, float, float] = (0.004, 0.004, 0.010)  # camera x, y, z
    scale_sigma: float = 0.03  # relative Gaussian noise on the hand scale
    crop_scale_jitter: float = 0.1  # crop side multiplied by U(1 - j, 1 + j)
    crop_shift_jitter: float = 0.05  # crop centre shifted by U(-j, j) times its side
    color_jitter: float = 0.2  # brightness, contrast and per-channel gain in U(1 - j, 1 + j)
    # Depth models only: the share of samples trained without depth (one network for RGB and
    # RGB-D); the others see the sensor model's reading (data/depth_sensor.py) of the clean depth.
    depth_absent_probability: float = 0.3
    # Depth models only: the share of the samples with depth whose empty background becomes a
    # plane (a wall, a table) U(*background_behind_m) behind the wrist, tilted up to 45 degrees
    # per axis: a real camera sees the room behind the hand, the renders do not.
    background_probability: float = 0.0
    background_behind_m: tuple[float, float] = (0.05, 0.35)


@dataclass(frozen=True)
class TrainConfig:
    """The optimization."""

    batch_size: int = 8  # images per iteration
    points_per_sample: int = 1024  # SDF query points drawn per image per iteration
    points_kept_per_sample: int = 8192  # labelled points held in memory per sample (float16)
    iterations: int = 15000  # total iterations (resumed runs continue towards it)
    minutes: float = 0.0  # wall-clock budget of this run, 0 = none; checkpoints when it ends
    learning_rate: float = 5e-4  # Adam; decayed by cosine to 5% at `iterations`
    clamp: float = 0.3  # SDF clamp, normalized units (x 0.12 m = 36 mm), above the coarse band
    eikonal_weight: float = 0.1  # weight of the mean (|grad sdf| - 1)^2 on the query points
    eikonal_fraction: float = 0.25  # share of each sample's points that get the eikonal term
    checkpoint_every: int = 500  # iterations between checkpoints (latest.pt and step_N.pt)
    keep_checkpoints: int = 3  # step_N.pt files kept (the oldest are deleted; 16 MB each)
    log_every: int = 25  # iterations between loss records
    val_every: int = 250  # iterations between validation losses
    val_samples: int = 32  # validation samples (fixed) for the validation loss
    seed: int = 0  # seeds torch and the numpy generator of the data sampling
    threads: int = 2  # torch intra-op threads
    init_weights: str = ''  # a new run starts from these weights ('' = from scratch)
    teacher: str = ''  # weights whose SDF replaces the labels (distillation; '' = the labels)
    augment: AugmentConfig = field(default_factory=AugmentConfig)


@dataclass(frozen=True)
class InferenceConfig:
    """Coarse-to-fine meshing at inference (the crop is the model's: EncoderConfig)."""

    coarse_resolution: int = 9  # grid points per axis of the first, dense level
    levels: int = 3  # refinements, each halving the spacing: 9 -> 17 -> 33 -> 65 points per axis
    # Refine cells whose smallest corner |sdf| <= band_factor x cell diagonal. 0.5 is exact for a
    # true SDF (a surface point is within half a diagonal of some corner), but the trained field
    # is small over wide regions, so 0.5 queries many points and hits the max_points cap before
    # the finest level; 0.1 scores the same, faster. A field whose surface is thinner than the
    # coarse values suggest needs the exact band: hence the fallback.
    band_factor: float = 0.1
    fallback_band_factor: float = 0.5  # meshed again with this when band_factor finds no surface
    max_points: int = 24000  # cap on queried points per image (bounds latency, see meshing.py)
    chunk_size: int = 4096  # query points per network call (larger chunks spill the caches)
    # Run the point network through torch.compile (needs a C++ compiler; falls back to eager
    # with a warning): same values, fewer passes over memory. docs/realtime.md.
    compile_query: bool = False
    # Query through sdf/folded_query.py: the decoder's affine inputs folded into one small
    # weight per image, fewer copies; the same values to float rounding. docs/realtime.md.
    folded_query: bool = True
    # A held object touches its hand: keep only the mesh pieces that come within this distance
    # of the conditioning hand's surface (the nearest piece when none does); None keeps all.
    # Off: with noisy hands the pieces away from the hand are often real.
    max_gap_to_hand_m: float | None = None
    # A depth model sees only the readings up to this far behind the wrist (None: all). It was
    # trained on renders with nothing behind the hand, and a room's readings there cost it a
    # fifth of its F@5 (docs/rgbd.md). The test-time depth fusion still gets every reading.
    network_depth_behind_wrist_m: float | None = 0.25


def replace_fields(config, **changes):
    """dataclasses.replace that also accepts nested 'a.b' keys and ignores None values."""
    from dataclasses import replace
    top, nested = {}, {}
    for key, value in changes.items():
        if value is None:
            continue
        if '.' in key:
            head, rest = key.split('.', 1)
            nested.setdefault(head, {})[rest] = value
        else:
            top[key] = value
    for head, sub in nested.items():
        top[head] = replace_fields(getattr(config, head), **sub)
    names = {f.name for f in fields(config)}
    unknown = set(top) - names
    if unknown:
        raise ValueError(f'unknown config fields {sorted(unknown)} for {type(config).__name__}')
    return replace(config, **top)
