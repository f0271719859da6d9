"""Correspondence datasets: MPI-FAUST and a synthetic, generated one."""
from torch_acs.datasets.cache import CorruptCacheWarning
from torch_acs.utils.files import default_cache_root, fingerprint
from torch_acs.datasets.faust import (FAUST, FAUSTNotFoundError, FAUSTSource, default_faust_root,
                                      load_faust_mesh)
from torch_acs.datasets.synthetic import (CREATURE_LIMBS, Limb, SyntheticCorrespondence,
                                          articulate, make_template)

__all__ = [
    'FAUST', 'FAUSTNotFoundError', 'FAUSTSource', 'default_faust_root', 'load_faust_mesh',
    'SyntheticCorrespondence', 'make_template', 'articulate', 'Limb', 'CREATURE_LIMBS',
    'CorruptCacheWarning', 'default_cache_root', 'fingerprint',
]
