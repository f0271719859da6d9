"""Correspondence networks: ACSCNN, the PyG baselines, and the model registry."""
from .acscnn import ACSCNN
from .registry import MODELS, ModelSpec, build_model, get_model, model_names, register_model

__all__ = ["ACSCNN", "MODELS", "ModelSpec", "build_model", "get_model", "model_names",
           "register_model"]
