"""Command-line flags of :class:`~torch_acs.experiment.RunConfig`, generated
from its fields (``--lr-decay-epoch`` for ``lr_decay_epoch``, ``--no-progress``
for ``progress``), and the inverse: the command line of a configuration."""
from __future__ import annotations

import argparse
import dataclasses
import shlex
from typing import Any, Dict, List, Optional, Sequence

from .config import RunConfig

__all__ = ["add_config_arguments", "config_from_args", "command_line", "flag"]

_TYPES = {"int": int, "float": float, "str": str}
PROGRAM = "python -m benchmarks train"


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _base_type(annotation: str) -> str:
    a = str(annotation)
    return a[len("Optional["):-1] if a.startswith("Optional[") else a


def add_config_arguments(parser: argparse.ArgumentParser,
                         defaults: Optional[Dict[str, Any]] = None) -> None:
    """One flag per field; every default is ``None`` ("not given"), so that
    :func:`config_from_args` can tell given flags from defaults (a resume takes
    unset values from the checkpoint)."""
    from torch_acs.experiment.data import DATASETS
    from torch_acs.models import MODELS

    shown = {**{f.name: f.default for f in dataclasses.fields(RunConfig)}, **(defaults or {})}
    choices = {"model": tuple(MODELS), "dataset": tuple(DATASETS), "test_dataset": tuple(DATASETS)}
    for f in dataclasses.fields(RunConfig):
        kind = _base_type(f.type)
        help_ = f"{f.metadata['help']} (default: {shown[f.name]!r})"
        if kind == "bool":
            if f.default:
                parser.add_argument("--no-" + f.name.replace("_", "-"), dest=f.name,
                                    action="store_false", default=None, help=help_)
            else:
                parser.add_argument(flag(f.name), dest=f.name, action="store_true",
                                    default=None, help=help_)
            continue
        parser.add_argument(flag(f.name), dest=f.name, type=_TYPES[kind], default=None,
                            choices=choices.get(f.name, f.metadata.get("choices")), help=help_)


def config_from_args(args: argparse.Namespace, defaults: Optional[Dict[str, Any]] = None
                     ) -> RunConfig:
    """The :class:`RunConfig` of parsed flags: given flags, else ``defaults``, else
    the field defaults."""
    values = dict(defaults or {})
    for f in dataclasses.fields(RunConfig):
        given = getattr(args, f.name, None)
        if given is not None:
            values[f.name] = given
    return RunConfig(**values)


def config_argv(cfg: RunConfig) -> List[str]:
    """Flags that rebuild ``cfg`` (fields at their default are left out)."""
    argv: List[str] = []
    for f in dataclasses.fields(RunConfig):
        value = getattr(cfg, f.name)
        if value == f.default:
            continue
        if isinstance(value, bool):
            argv.append(flag(f.name) if value else "--no-" + f.name.replace("_", "-"))
        else:
            argv += [flag(f.name), str(value)]
    return argv


def command_line(cfg: RunConfig, extra: Sequence[str] = ()) -> str:
    return " ".join([PROGRAM] + [shlex.quote(a) for a in [*config_argv(cfg), *extra]])
