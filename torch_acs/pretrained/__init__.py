"""Trained correspondence models that ship with the package (no download).

    >>> from torch_acs.pretrained import faust_correspondence
    >>> model = faust_correspondence()
    >>> template_vertex = model.predict("my_scan.obj")     # LongTensor [N]

See :func:`faust_correspondence` for what it was trained on and how well it does;
:func:`faust_acscnn_paper` is the paper's constant-input model, valid on the FAUST
registrations' triangulation only.
"""
from .model import (CorrespondenceModel, connectivity_signature, export_weights,
                    faust_acscnn_paper, faust_correspondence, load_weights)

__all__ = ["CorrespondenceModel", "faust_correspondence", "faust_acscnn_paper", "load_weights",
           "export_weights", "connectivity_signature"]
