"""Datasets and derived data: object crops for training/evaluation, coarse point clouds."""

from catpose.data.crops import GroundTruth, GroundTruthAccessError, ObjectCropDataset

__all__ = ["ObjectCropDataset", "GroundTruth", "GroundTruthAccessError"]
