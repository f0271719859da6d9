"""Trained correspondence models that ship with the package (no download).

    >>> from torch_acs.pretrained import faust_correspondence
    >>> model = faust_correspondence()
    >>> template_vertex = model.predict("my_scan.obj")     # LongTensor [N]

See :func:`faust_correspondence` for what it was trained on and how well it does.
"""
from .model import CorrespondenceModel, export_weights, faust_correspondence, load_weights

__all__ = ["CorrespondenceModel", "faust_correspondence", "load_weights", "export_weights"]
