"""The dataset plan: which objects exist, which split each belongs to, which shard makes what.

Everything here is a pure function of the generation settings, so a plan can be rebuilt exactly
to resume an interrupted run. Splits are by object instance: an object's samples all go to one of
train / val / test, and the objects of the held-out families form a fourth split,
`heldout_family`, never seen in the other three. A fifth, `heldout_real`, holds the imported
held-out meshes (a folder of their own: generate.GenerateConfig.heldout_objects_dir), which no
other split uses. Each shard holds samples of one split only.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ihoi_core.data.objects import FAMILIES
from ihoi_core.data.sample import ObjectSpec

SPLITS = ('train', 'val', 'test', 'heldout_family', 'heldout_real')
# New plan fields left out of the fingerprint at their defaults (older folders still resume).
_OPTIONAL_FIELDS = {'heldout_real_fraction': 0.0, 'num_heldout_objects': 0}


@dataclass(frozen=True)
class PlanConfig:
    """Dataset size, splits and object sources."""

    n: int  # samples in all splits together
    seed: int  # the one seed everything derives from
    shard_size: int = 32  # samples per shard file
    grasps_per_object: int = 4  # samples (each its own grasp and view) per object instance
    val_fraction: float = 0.05  # share of samples from validation objects
    test_fraction: float = 0.05  # share of samples from test objects
    heldout_fraction: float = 0.05  # share of samples from the held-out families
    heldout_families: tuple[str, ...] = ('cone',)  # families kept out of train, val and test
    families: tuple[str, ...] = tuple(FAMILIES)  # procedural families in use
    num_user_objects: int = 0  # imported meshes available (mesh_import order)
    procedural_fraction: float = 1.0  # share of object slots filled procedurally (rest: user)
    heldout_real_fraction: float = 0.0  # share of samples from the held-out imported meshes
    num_heldout_objects: int = 0  # held-out meshes imported, indexed after the user meshes


@dataclass
class ShardPlan:
    """One shard: a split and a run of that split's sample slots."""

    index: int  # global shard number (file name)
    split: str
    first: int  # first sample slot within the split
    count: int  # slots in this shard
    objects: list = field(default_factory=list)  # ObjectSpec per slot


def split_counts(config: PlanConfig) -> dict[str, int]:
    """Samples per split."""
    heldout = [f for f in config.heldout_families if f in config.families]
    n_val = int(round(config.n * config.val_fraction))
    n_test = int(round(config.n * config.test_fraction))
    n_held = int(round(config.n * config.heldout_fraction)) if heldout and \
        config.procedural_fraction > 0 else 0
    n_real = int(round(config.n * config.heldout_real_fraction)) \
        if config.num_heldout_objects > 0 else 0
    return {'train': config.n - n_val - n_test - n_held - n_real, 'val': n_val, 'test': n_test,
            'heldout_family': n_held, 'heldout_real': n_real}


def _user_split(config: PlanConfig) -> dict[int, str]:
    """Imported meshes to splits by instance: a seeded shuffle, ~val/test fractions, train first."""
    k = config.num_user_objects
    order = np.random.default_rng([config.seed, 7]).permutation(k)
    n_val = int(round(k * config.val_fraction)) if k >= 10 else 0
    n_test = int(round(k * config.test_fraction)) if k >= 10 else 0
    out = {}
    for rank, idx in enumerate(order):
        out[int(idx)] = 'val' if rank < n_val else ('test' if rank < n_val + n_test else 'train')
    return out


def object_specs(config: PlanConfig) -> dict[str, list[ObjectSpec]]:
    """The object behind every group of grasps_per_object slots, per split."""
    counts = split_counts(config)
    heldout = [f for f in config.heldout_families if f in config.families]
    regular = [f for f in config.families if f not in heldout]
    user_split = _user_split(config)
    specs: dict[str, list[ObjectSpec]] = {}
    serial = 0
    for s_index, split in enumerate(SPLITS):
        n_objects = math.ceil(counts[split] / config.grasps_per_object)
        if split == 'heldout_real':  # the held-out meshes only, each in turn
            first = config.num_user_objects
            specs[split] = []
            for k in range(n_objects):
                serial += 1
                idx = first + k % config.num_heldout_objects
                specs[split].append(ObjectSpec(f'user{idx:04d}', 'user', 0, idx))
            continue
        rng = np.random.default_rng([config.seed, 11, s_index])
        pool = heldout if split == 'heldout_family' else regular
        users = [i for i, sp in user_split.items() if sp == split]
        out, n_user, n_proc, cycle = [], 0, 0, []
        for _ in range(n_objects):
            serial += 1
            if users and (not pool or rng.uniform() >= config.procedural_fraction):
                idx = users[n_user % len(users)]
                n_user += 1
                out.append(ObjectSpec(f'user{idx:04d}', 'user', 0, idx))
                continue
            if not pool:
                raise ValueError(f'split {split} needs objects but has no family or mesh')
            if n_proc % len(pool) == 0:  # every family once per cycle, in a seeded order
                cycle = [str(f) for f in rng.permutation(pool)]
            family = cycle[n_proc % len(pool)]
            n_proc += 1
            out.append(ObjectSpec(f'{family}_{serial:06d}', family,
                                  int(np.random.default_rng([config.seed, 13, serial])
                                      .integers(2 ** 62))))
        specs[split] = out
    return specs


def make_plan(config: PlanConfig) -> list[ShardPlan]:
    """All shards, train first; within a split, slot i uses object i // grasps_per_object."""
    counts = split_counts(config)
    specs = object_specs(config)
    shards = []
    for split in SPLITS:
        for first in range(0, counts[split], config.shard_size):
            count = min(config.shard_size, counts[split] - first)
            objs = [specs[split][i // config.grasps_per_object]
                    for i in range(first, first + count)]
            shards.append(ShardPlan(len(shards), split, first, count, objs))
    return shards


def plan_fingerprint(config: PlanConfig) -> dict:
    """What must match for a resumed run to continue an existing folder."""
    d = asdict(config)
    d['heldout_families'] = list(config.heldout_families)
    d['families'] = list(config.families)
    for name, default in _OPTIONAL_FIELDS.items():
        if d[name] == default:
            del d[name]
    return d
