"""The experiment API: one typed path from a configuration to a result.

* :class:`RunConfig` (:mod:`.config`) -- what a run computes and how it runs,
  serialisable, with a per-field resume policy;
* :data:`DATASETS` (:mod:`.data`) -- datasets by name; :data:`torch_acs.models.MODELS`
  -- models by name (builder, options, default learning rate);
* :func:`train` (:mod:`.training`) -- the loop, writing a checkpoint every epoch;
* :func:`merge_resume` (:mod:`.checkpoint`) -- the rules of a resume;
* :func:`result_record` (:mod:`.record`) -- the ``result.json`` record.

    >>> from torch_acs.experiment import RunConfig, train
    >>> res = train(RunConfig(model="acscnn", dataset="synthetic", epochs=2,
    ...                       num_angles=2, K=3, hidden=8, layers=2, out="runs/tiny"))
    >>> res["acc_0"], res["princeton"]["curve"][:3]

The command line ``python -m benchmarks train`` maps one flag to each field.
"""
from .checkpoint import CHECKPOINT_FORMAT, ResumeError, load_checkpoint, merge_resume
from .config import RunConfig
from .data import (DATASETS, DatasetSpec, ExperimentData, get_dataset, load_data,
                   register_dataset, with_input)
from .record import RESULT_FORMAT, machine_info, princeton_summary, result_record
from .training import RunError, build_run_model, predict, train

__all__ = ["RunConfig", "DATASETS", "DatasetSpec", "ExperimentData", "register_dataset",
           "get_dataset", "load_data", "with_input", "train", "predict", "build_run_model",
           "RunError", "ResumeError", "merge_resume", "load_checkpoint", "CHECKPOINT_FORMAT",
           "RESULT_FORMAT", "result_record", "princeton_summary", "machine_info"]
