"""File helpers shared by every writer of the package and its benchmarks: the
cache location, stable keys that describe a (pre-)transform, atomic writes, and
the read-or-recompute pattern of the per-mesh array caches."""
from __future__ import annotations

import functools
import hashlib
import json
import os
import stat
import sys
import tempfile
import types
import warnings
from pathlib import Path
from typing import Any, BinaryIO, Callable, Mapping, Optional, Type, TypeVar

import numpy as np
import torch

__all__ = ['default_cache_root', 'is_writable_location', 'fingerprint', 'key_digest',
           'atomic_write', 'atomic_save', 'write_json', 'read_cache_file', 'write_cache_file',
           'read_cached_arrays', 'write_cached_arrays']

_T = TypeVar('_T')


def default_cache_root() -> Path:
    """``$TORCH_ACS_CACHE``, else ``$XDG_CACHE_HOME/torch_acs``, else
    ``~/.cache/torch_acs``."""
    if os.environ.get('TORCH_ACS_CACHE'):
        return Path(os.environ['TORCH_ACS_CACHE']).expanduser()
    xdg = os.environ.get('XDG_CACHE_HOME')
    base = Path(xdg).expanduser() if xdg else Path.home() / '.cache'
    return base / 'torch_acs'


def is_writable_location(path: Path) -> bool:
    """Whether ``path`` is a writable folder, or could be created under its
    nearest existing ancestor.

    A folder whose permission bits grant no write access counts as read-only
    even for the super-user (who could write there anyway): shared data
    folders are often protected only that way.
    """
    path = Path(path).absolute()
    for candidate in (path, *path.parents):
        if candidate.exists():
            if not candidate.is_dir():
                return False
            any_write_bit = candidate.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)
            return bool(any_write_bit) and os.access(candidate, os.W_OK | os.X_OK)
    return False


def fingerprint(obj: Any, _depth: int = 0) -> str:
    """A stable text description of a (pre-)transform or filter.

    Unlike ``repr`` (which for :class:`BaseTransform` shows only the class name
    unless the class overrides it, and for plain objects contains a memory
    address), this includes the object's attributes, recursively, so changing
    a transform's parameters changes its fingerprint.  Described are:

    * plain functions (and lambdas) by qualified name, byte code and
      constants, the values of their closure cells and their default
      arguments (``__defaults__`` and ``__kwdefaults__``);
    * :func:`functools.partial` objects by their function, positional
      arguments and keywords;
    * bound methods by their function and the object they are bound to
      (``obj.transform`` changes with ``obj``'s attributes);
    * built-in functions and classes by qualified name only;
    * other objects by class and attributes (``__dict__``, less the names in
      the class's ``fingerprint_exclude`` tuple: locations such as a cache
      folder, which do not change what the object computes), else by ``repr``
      unless that holds a memory address.

    Not detected (pass ``force_reload=True`` after such a change): the module
    globals a function reads (a module-level constant it uses), the functions
    it calls, and changes to a transform's *source code* that leave its byte
    code, attributes and arguments alone, such as edits to a class's methods.
    """
    if _depth > 8:
        return f'<{type(obj).__qualname__}>'
    deeper = _depth + 1
    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        return repr(obj)
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = [fingerprint(x, deeper) for x in obj]
        if isinstance(obj, (set, frozenset)):
            items.sort()
        return f'{type(obj).__name__}[{", ".join(items)}]'
    if isinstance(obj, dict):
        items = sorted(f'{fingerprint(k, deeper)}: {fingerprint(v, deeper)}'
                       for k, v in obj.items())
        return '{' + ', '.join(items) + '}'
    if isinstance(obj, torch.Tensor):
        obj = obj.detach().cpu()
        if obj.dtype == torch.bfloat16:  # numpy has no bfloat16: its bits, named so
            digest = hashlib.sha1(obj.contiguous().view(torch.int16).numpy().tobytes())
            return f'tensor(torch.bfloat16, {list(obj.shape)}, {digest.hexdigest()[:16]})'
        obj = obj.numpy()
    if isinstance(obj, np.ndarray):
        digest = hashlib.sha1(np.ascontiguousarray(obj).tobytes()).hexdigest()[:16]
        return f'array({obj.dtype}, {list(obj.shape)}, {digest})'
    if isinstance(obj, types.FunctionType):
        return _function_fingerprint(obj, deeper)
    if isinstance(obj, functools.partial):
        return (f'functools.partial({fingerprint(obj.func, deeper)}, '
                f'{fingerprint(obj.args, deeper)}, {fingerprint(obj.keywords, deeper)})')
    if isinstance(obj, types.MethodType):
        return f'{fingerprint(obj.__func__, deeper)} of {fingerprint(obj.__self__, deeper)}'
    if isinstance(obj, (types.BuiltinFunctionType, type)):
        return f'{getattr(obj, "__module__", "")}.{getattr(obj, "__qualname__", repr(obj))}'
    name = f'{type(obj).__module__}.{type(obj).__qualname__}'
    state = getattr(obj, '__dict__', None)
    if state is None:
        text = repr(obj)
        return name if ' at 0x' in text else f'{name}:{text}'
    excluded = getattr(type(obj), 'fingerprint_exclude', ())
    state = {k: v for k, v in state.items() if k not in excluded}
    return f'{name}({fingerprint(state, deeper)})'


def _function_fingerprint(function: types.FunctionType, depth: int) -> str:
    """Qualified name, a digest of byte code and constants, then (where there are
    any) the closure cells' values and the default arguments."""
    digest = hashlib.sha1(_code_text(function.__code__).encode()).hexdigest()[:16]
    closure = [fingerprint(c.cell_contents, depth) for c in (function.__closure__ or ())]
    text = f'{function.__module__}.{function.__qualname__}#{digest}{closure if closure else ""}'
    if function.__defaults__:
        text += f' defaults={fingerprint(function.__defaults__, depth)}'
    if function.__kwdefaults__:
        text += f' kwdefaults={fingerprint(function.__kwdefaults__, depth)}'
    return text


def _code_text(code: types.CodeType) -> str:
    """Byte code, constants and the names it reads of ``code``; nested code
    objects (inner functions, lambdas, comprehensions) described the same way
    (their ``repr`` holds a memory address, which would give a new key on every
    run), set constants in a fixed order (theirs follows the string hash seed)."""
    consts = [_code_text(c) if isinstance(c, types.CodeType)
              else repr(sorted(c, key=repr)) if isinstance(c, frozenset)  # hash-seed order
              else repr(c) for c in code.co_consts]
    # co_names: the globals and attributes it reads (np.sin and np.cos differ only there)
    return f'{code.co_code.hex()}({", ".join(consts)}){code.co_names}'


def key_digest(key: str) -> str:
    """Short hex digest used in cache file names."""
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(stream)`` on a temporary file beside ``path``, then rename it
    over ``path``: an interrupted write never leaves a partial file there."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


#: Packages whose frames a warning (a cache's, ``read_mesh``'s) skips to reach the
#: user's line: ours, and those that call into ours (a PyG transform's
#: ``__call__``, ``nn.Module``).
_LIBRARY_PACKAGES = ('torch_acs', 'torch_geometric', 'torch')


def caller_stacklevel() -> int:
    """The ``stacklevel`` that makes a ``warnings.warn`` in the caller of this
    function name the first frame outside :data:`_LIBRARY_PACKAGES` (the
    user's line), however deep inside them the warning is raised."""
    folders = tuple(os.path.dirname(os.path.abspath(module.__file__)) + os.sep
                    for module in map(sys.modules.get, _LIBRARY_PACKAGES)
                    if module is not None and getattr(module, '__file__', None))
    frame, level = sys._getframe(1), 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(folders):
        frame, level = frame.f_back, level + 1
    return level


def read_cache_file(path: Path, load: Callable[[Path], _T], what: str,
                    category: Type[Warning] = UserWarning) -> Optional[_T]:
    """``load(path)``, or None when there is no file at ``path`` or ``load``
    fails on it (then with a ``category`` warning that names the file and the
    error: the caller recomputes ``what`` and overwrites the file).  ``load``
    raises on content it cannot use, so a truncated, foreign or implausible file
    is never returned."""
    path = Path(path)
    try:
        if not path.exists():
            return None
        return load(path)
    except Exception as error:  # noqa: BLE001 - any failure means "recompute"
        warnings.warn(f'cache file {path} is unreadable or invalid ({type(error).__name__}: '
                      f'{error}); computing the {what} again', category,
                      stacklevel=caller_stacklevel())
        return None


def write_cache_file(path: Path, write: Callable[[BinaryIO], None], what: str,
                     category: Type[Warning] = UserWarning) -> None:
    """:func:`atomic_write` for a cache: a folder that cannot be written gives a
    ``category`` warning instead of an error (the result is used uncached)."""
    try:
        atomic_write(Path(path), write)
    except OSError as error:
        warnings.warn(f'could not write the cache file {path} ({error}); the {what} is used '
                      f'without being cached', category, stacklevel=caller_stacklevel())


def read_cached_arrays(path: Path, names: tuple, check: Callable[..., None], what: str,
                       category: Type[Warning] = UserWarning) -> Optional[tuple]:
    """The arrays ``names`` of the ``.npz`` file at ``path`` (no pickles), or
    None as in :func:`read_cache_file`; ``check(*arrays)`` raises on arrays the
    caller cannot use (wrong dtype or shape, non-finite values)."""
    def load(file: Path) -> tuple:
        with np.load(file, allow_pickle=False) as stored:
            arrays = tuple(np.array(stored[name]) for name in names)
        check(*arrays)
        return arrays

    return read_cache_file(path, load, what, category)


def write_cached_arrays(path: Path, arrays: Mapping[str, np.ndarray], what: str,
                        category: Type[Warning] = UserWarning) -> None:
    """Store ``arrays`` as an ``.npz`` file at ``path`` (:func:`write_cache_file`)."""
    write_cache_file(path, lambda stream: np.savez(stream, **arrays), what, category)


def atomic_save(obj: Any, path: Path) -> None:
    """``torch.save`` to ``path`` atomically (see :func:`atomic_write`)."""
    atomic_write(path, lambda stream: torch.save(obj, stream))


def _json_default(obj):
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json(path: Path, obj: Any) -> None:
    """``obj`` as indented JSON (numpy scalars/arrays and paths converted), written
    atomically (see :func:`atomic_write`)."""
    text = json.dumps(obj, indent=1, default=_json_default).encode()
    atomic_write(Path(path), lambda f: f.write(text + b"\n"))
