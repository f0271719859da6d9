"""Correspondence datasets: MPI-FAUST, FAUST remeshed, SCAPE, a folder of your
own meshes, and a synthetic, generated one."""
from torch_acs.datasets.cache import CorruptCacheWarning
from torch_acs.utils.files import default_cache_root, fingerprint
from torch_acs.datasets.faust import (FAUST, FAUSTNotFoundError, FAUSTSource, default_faust_root,
                                      load_faust_mesh)
from torch_acs.datasets.base import UNLABELLED, CorrespondenceDataset
from torch_acs.datasets.faust_remeshed import (FAUSTRemeshed, FAUSTRemeshedNotFoundError,
                                               default_faust_remeshed_root, labels_from_samples)
from torch_acs.datasets.scape import SCAPE, SCAPENotFoundError, default_scape_root, scape_split
from torch_acs.datasets.folder import MeshCorrespondenceFolder, read_labels
from torch_acs.datasets.synthetic import (CREATURE_LIMBS, Limb, SyntheticCorrespondence,
                                          articulate, make_template)

__all__ = [
    'FAUST', 'FAUSTNotFoundError', 'FAUSTSource', 'default_faust_root', 'load_faust_mesh',
    'SyntheticCorrespondence', 'make_template', 'articulate', 'Limb', 'CREATURE_LIMBS',
    'FAUSTRemeshed', 'FAUSTRemeshedNotFoundError', 'default_faust_remeshed_root',
    'labels_from_samples', 'SCAPE', 'SCAPENotFoundError', 'default_scape_root', 'scape_split',
    'MeshCorrespondenceFolder', 'read_labels', 'CorrespondenceDataset', 'UNLABELLED',
    'CorruptCacheWarning', 'default_cache_root', 'fingerprint',
]
