from .albo import ALBOTransform
from .parallel import parallel_pre_transform
from .shared import shared_pre_transform

__all__ = ["ALBOTransform", "parallel_pre_transform", "shared_pre_transform"]
