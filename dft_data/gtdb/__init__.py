"""GT database: every labelled object's points (box-local), label, box and KITTI difficulty, from the
KITTI object dataset or tracking sequences (with each track's consecutive-frame pairs)."""

from dft_data.gtdb.build import SOURCES, build_gtdb, cut_objects, track_pairs
from dft_data.gtdb.database import GTDatabase, write_gtdb
from dft_data.gtdb.difficulty import DIFFICULTY_NAMES, EASY, HARD, MODERATE, UNKNOWN, kitti_difficulty

__all__ = [
    "DIFFICULTY_NAMES",
    "EASY",
    "HARD",
    "MODERATE",
    "SOURCES",
    "UNKNOWN",
    "GTDatabase",
    "build_gtdb",
    "cut_objects",
    "kitti_difficulty",
    "track_pairs",
    "write_gtdb",
]
