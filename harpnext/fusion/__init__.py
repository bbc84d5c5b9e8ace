"""Temporal fusion: each scan's class probabilities voted with those of scans before and after it.

``voxels`` finds, for every point, the nearest point of another scan with a sorted voxel hash on
the device; ``vote`` weighs and gates the neighbours' votes so that moving things are not smeared;
``window`` slides over a log holding only the scans the vote still needs; ``registration``
(optional, KISS-ICP) gives poses to logs that carry none.
"""

from harpnext.fusion.classes import flat_mask, movable_mask
from harpnext.fusion.vote import Neighbour, fuse_votes
from harpnext.fusion.voxels import VoxelVotes
from harpnext.fusion.window import FusedScan, ScanVotes, TemporalFusion, neighbour_offsets

__all__ = [
    "FusedScan",
    "Neighbour",
    "ScanVotes",
    "TemporalFusion",
    "VoxelVotes",
    "flat_mask",
    "fuse_votes",
    "movable_mask",
    "neighbour_offsets",
]
