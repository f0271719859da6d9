"""Optional dependencies, imported when first needed."""
from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["optional_import"]


def optional_import(module: str, extra: str, purpose: str = "") -> ModuleType:
    """``import module``, or an :class:`ImportError` naming the extra that installs it
    (``pip install "torch_acs[extra]"``) and what needs it."""
    try:
        return importlib.import_module(module)
    except ImportError as error:
        what = f" for {purpose}" if purpose else ""
        raise ImportError(f"{module} is needed{what} but is not installed: "
                          f'pip install "torch_acs[{extra}]" (or pip install '
                          f"{module.split('.')[0]})") from error
