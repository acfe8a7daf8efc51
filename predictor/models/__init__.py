"""Networks: the context encoders (the paper's agent-centric VectorNet, the scene-centric one) and the TNT heads."""

from predictor.models.scene_encoder import SceneEncoder
from predictor.models.tnt_net import TNTNet
from predictor.models.vectornet import GlobalGraph, SubGraph, VectorNet

__all__ = ["GlobalGraph", "SceneEncoder", "SubGraph", "TNTNet", "VectorNet"]
