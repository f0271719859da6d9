"""Every correspondence model by name: how to build it, which options it takes,
their defaults and its default learning rate, in one table.

    >>> from torch_acs.models import MODELS, build_model
    >>> MODELS["spline"].lr, MODELS["spline"].defaults
    (0.01, {'kernel_size': 5})
    >>> net = build_model("cheb", num_classes=6890, K=8)

A new model plugs in with one :func:`register_model` call; the experiment
harness (:mod:`torch_acs.experiment`) and the command line read this table
and nothing else.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Mapping, Tuple

from torch import nn

from . import baselines

__all__ = ["ModelSpec", "MODELS", "COMMON_OPTIONS", "register_model", "get_model", "model_names",
           "build_model"]

#: Keyword arguments every builder takes.
COMMON_OPTIONS = ("hidden", "num_layers", "head_hidden", "dropout")


@dataclass(frozen=True)
class ModelSpec:
    """One registered model.

    Args:
        name (str): Registry key.
        builder (callable): ``builder(in_channels, num_classes, hidden, num_layers,
            head_hidden, dropout, **options) -> nn.Module`` whose ``forward(data)``
            returns class scores ``[num_nodes, num_classes]``.
        options (tuple of str): The model-specific keyword arguments it accepts.
        defaults (dict): Values the experiments use for options left unset.
        lr (float): Default Adam learning rate.
        inputs (tuple of str): The ``Data`` fields the model reads.
    """
    name: str
    builder: Callable[..., nn.Module]
    options: Tuple[str, ...] = ()
    defaults: Mapping[str, Any] = field(default_factory=dict)
    lr: float = 1e-3
    inputs: Tuple[str, ...] = ("x", "edge_index")


MODELS: Dict[str, ModelSpec] = {}


def register_model(spec: ModelSpec, replace: bool = False) -> ModelSpec:
    """Add ``spec`` to :data:`MODELS` (an existing name needs ``replace=True``)."""
    if spec.name in MODELS and not replace:
        raise ValueError(f"a model named {spec.name!r} is registered already "
                         f"(pass replace=True to override it)")
    unknown = set(spec.defaults) - set(spec.options)
    if unknown:
        raise ValueError(f"{spec.name}: defaults for options it does not take: {sorted(unknown)}")
    MODELS[spec.name] = spec
    return spec


def model_names() -> Tuple[str, ...]:
    """Names of the registered models, in registration order."""
    return tuple(MODELS)


def get_model(name: str) -> ModelSpec:
    """The :class:`ModelSpec` called ``name``, or a :class:`ValueError` listing the choices."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(MODELS)}") from None


def build_model(name: str, num_classes: int, in_channels: int = 1, hidden: int = 64,
                num_layers: int = 6, head_hidden: int = 256, dropout: float = 0.5,
                **options) -> nn.Module:
    """Build a registered model; ``forward(data)`` returns ``[num_nodes, num_classes]``.

    Args:
        name (str): A key of :data:`MODELS` (``acscnn``, ``gcn``, ``cheb``, ``spline``,
            ``feast``, ``gmm`` and any registered later).
        num_classes (int): Number of reference vertices (6890 on FAUST).
        in_channels (int, optional): Input feature size (1 for the constant input,
            3 for xyz). (default: :obj:`1`)
        hidden (int, optional): Convolution width. (default: :obj:`64`)
        num_layers (int, optional): Number of convolutions. (default: :obj:`6`)
        head_hidden (int, optional): Hidden width of the head. (default: :obj:`256`)
        dropout (float, optional): Dropout in the head. (default: :obj:`0.5`)
        **options: Model-specific options (``MODELS[name].options``, e.g. ``K`` and
            ``num_angles`` for ACSCNN); one the model does not take raises
            :class:`TypeError`.  Unset ones take the builder's own default.
    """
    spec = get_model(name)
    unknown = sorted(set(options) - set(spec.options))
    if unknown:
        raise TypeError(f"model {name!r} takes no option(s) {unknown}; it accepts "
                        f"{list(COMMON_OPTIONS) + list(spec.options)}")
    if num_layers < 1:
        raise ValueError(f"num_layers must be at least 1 (got {num_layers})")
    return spec.builder(in_channels, num_classes, hidden, num_layers, head_hidden, dropout,
                        **options)


_PSEUDO = ("x", "edge_index", "edge_attr")
for _spec in (
    ModelSpec("acscnn", baselines.acscnn_net, ("K", "num_angles"), inputs=("x", "albo_index",
                                                                        "albo_weight")),
    ModelSpec("gcn", baselines.gcn_net),
    ModelSpec("cheb", baselines.cheb_net, ("K",)),
    ModelSpec("spline", baselines.spline_net, ("kernel_size", "degree", "spline_backend", "widths"),
              defaults={"kernel_size": 5}, lr=0.01, inputs=_PSEUDO),
    ModelSpec("feast", baselines.feast_net, ("heads",)),
    ModelSpec("gmm", baselines.gmm_net, ("kernel_size",), defaults={"kernel_size": 10},
              inputs=_PSEUDO),
):
    register_model(_spec)
