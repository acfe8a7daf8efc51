"""Networks: the VectorNet context encoder and the TNT heads."""

from predictor.models.tnt import TNTNet
from predictor.models.vectornet import GlobalGraph, SubGraph, VectorNet

__all__ = ["GlobalGraph", "SubGraph", "TNTNet", "VectorNet"]
