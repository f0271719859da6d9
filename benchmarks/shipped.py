"""What the benchmarks of the shipped FAUST model share: its options, the model,
a dataset's test shapes and the template's geodesic distances."""
from __future__ import annotations

import argparse


def add_shipped_arguments(p: argparse.ArgumentParser, dataset: str = "faust_r") -> None:
    """``--dataset``, ``--limit``, ``--weights``, ``--threads``, ``--out``."""
    p.add_argument("--dataset", default=dataset,
                   help="registered dataset whose reference is the FAUST template")
    p.add_argument("--limit", type=int, default=None, help="first N test shapes only")
    p.add_argument("--weights", default=None, help="weights file (default: the shipped one)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON report")


def load_shipped(args: argparse.Namespace):
    """``(model, shapes, template, geodesic)`` for the options of
    :func:`add_shipped_arguments` (and ``torch`` set to ``--threads``)."""
    import torch

    from torch_acs.experiment import RunConfig, get_dataset
    from torch_acs.metrics import GeodesicDistances
    from torch_acs.pretrained import faust_correspondence, load_weights

    torch.set_num_threads(args.threads)
    model = faust_correspondence() if args.weights is None else load_weights(args.weights)
    cfg = RunConfig(dataset=args.dataset, progress=False)
    shapes, _, _ = get_dataset(args.dataset).loader(cfg, "test", None, None)
    shapes = shapes[:args.limit] if args.limit else shapes
    _, template = model._reference(None)
    return model, shapes, template, GeodesicDistances(template.pos, template.face,
                                                      progress=False)
