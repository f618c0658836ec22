"""The layout of terrain_som/samples: a learner's stored samples, numbered (issue 24).

One sensor_msgs/PointCloud2 per batch, one point per sample in seq order: the descriptor
profile's fields (float64: the trail's values bit for bit), ``seq`` (float64, exact below
2**53: the sample's index in the robot's own trail) and ``stamp`` [s]; header.frame_id is
the profile's name, so a fleet refuses another profile by name.  ``samples_since``
(std_msgs/UInt64) asks a learner for its samples from a seq again.  docs/design/fleet.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sensor_msgs.msg import PointCloud2

from terrain_som.core.descriptor import PROFILES, get_profile
from terrain_som.ros.conversions import ConversionError
from terrain_som.ros.pointcloud import array_to_pointcloud2, pointcloud2_to_array

#: Fields after the descriptor's: the sample's seq and stamp [s].
SEQ, STAMP = 'seq', 'stamp'
#: Most samples in one message (a samples_since answer is split into such batches).
BATCH = 500
#: Most batches sent for one samples_since request (the peer asks again from where it is).
MAX_BATCHES = 40


def samples_dtype(profile) -> np.dtype:
    """Point layout of a samples batch of ``profile``: its fields, seq, stamp (float64)."""
    names = (*get_profile(profile).fields, SEQ, STAMP)
    return np.dtype([(n, '<f8') for n in names])


@dataclass(frozen=True)
class SampleBatch:
    """Samples first_seq, first_seq + 1, ... of one robot: stamps (n,) [s], X (n, dim)."""

    profile: str
    first_seq: int
    stamps: np.ndarray
    X: np.ndarray


def encode_samples(profile, first_seq: int, stamps, X, stamp=None) -> PointCloud2:
    """Return the samples message of records first_seq, first_seq + 1, ... (stamps [s], X)."""
    prof = get_profile(profile)
    stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
    X = np.asarray(X, dtype=np.float64).reshape(len(stamps), prof.dim)
    arr = np.zeros(len(stamps), dtype=samples_dtype(prof))
    for i, name in enumerate(prof.fields):
        arr[name] = X[:, i]
    arr[SEQ] = np.arange(first_seq, first_seq + len(stamps), dtype=np.float64)
    arr[STAMP] = stamps
    return array_to_pointcloud2(arr, frame_id=prof.name, stamp=stamp, is_dense=True)


def decode_samples(msg: PointCloud2) -> SampleBatch:
    """Read a samples message; raise ConversionError if it is not one (profile, layout).

    The profile is the header's frame_id; the seqs must be consecutive integers.
    """
    name = msg.header.frame_id
    if name not in PROFILES:
        raise ConversionError(f'samples of unknown descriptor profile {name!r}')
    prof = PROFILES[name]
    arr = pointcloud2_to_array(msg).reshape(-1)
    names = arr.dtype.names or ()
    want = (*prof.fields, SEQ, STAMP)
    if tuple(names) != want:
        raise ConversionError(f'samples fields {list(names)}, expected {list(want)}')
    seq = arr[SEQ]
    if not len(arr):
        raise ConversionError('an empty samples batch')
    first = int(seq[0])
    if first < 0 or not np.array_equal(seq, first + np.arange(len(arr))):
        raise ConversionError('samples seq are not consecutive non-negative integers')
    X = np.stack([arr[f].astype(np.float64) for f in prof.fields], axis=1).reshape(-1, prof.dim)
    return SampleBatch(name, first, arr[STAMP].astype(np.float64), X)
