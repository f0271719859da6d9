"""Package-wide helpers (files and caches)."""
from .files import (atomic_save, atomic_write, default_cache_root, fingerprint,
                    is_writable_location, key_digest)

__all__ = ['atomic_save', 'atomic_write', 'default_cache_root', 'fingerprint',
           'is_writable_location', 'key_digest']
