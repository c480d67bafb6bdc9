"""Training CTRL-C: ONE loop for one CPU, one GPU or N GPUs / nodes (``torchrun`` + DDP).

    ctrlc train --config cpu-small --data synthetic:1 --data panos:DIR:2 --out out/run
    torchrun --nproc_per_node 8 -m apps.cli train --config paper --data list:gsv_train.csv --precision bf16

One job per module (the layout of DETR's ``engine.py`` / ``main.py`` / ``util/``):

* ``config.py`` (plain Python): :class:`TrainConfig`, presets in :data:`RECIPES` (``paper``,
  ``cpu-small``), every field (and every ``model.<ModelConfig field>``) overridable by
  ``KEY=VALUE`` strings (:func:`apply_overrides`); the resolved config goes to
  ``<out>/config.json`` and into every checkpoint (``train_config``).
* ``engine.py``: :func:`train` and the :class:`Trainer` (the loop, checkpoints, stops).
* ``loader.py``: the data of one rank (``data.sources``: synthetic scenes, panorama crops split
  by panorama, ground-truth lists, mixed with weights). Every sample is a pure function of
  (seed, epoch, index), so a resumed run sees exactly the batches the uninterrupted one would.
* ``validation.py``: the fixed validation samples, one pass over them, the hooks' previews.
* ``distributed.py``: rank, world, device and collectives. Under ``torchrun`` each rank draws its
  share of every epoch and the loss terms are averaged over ranks before they are logged;
  ``batch_size`` is GLOBAL (each of N ranks takes ``batch_size / N``). Only rank 0 writes the
  log and the checkpoints, validates and calls the hooks.
* ``events.py`` (no torch): the hook payloads :class:`StepInfo`, :class:`EvalInfo` (with
  :class:`SamplePreview`), :class:`CheckpointInfo` and the :class:`TrainResult`. Hooks are
  objects with any of ``on_step``, ``on_eval``, ``on_checkpoint``, called in the training thread:
  a live viewer hands the payload to a bounded queue and returns. The engine imports no viewer.
* ``run_folder.py``: ``log.jsonl`` (written and read back), the checkpoints of a run folder,
  :func:`summarize_log`; ``previews.py``: the hooks' previews on disk and the replay of a run.

Precision: ``bf16`` runs the forward under ``torch.autocast`` on CPU and CUDA with float32 losses,
weights and optimizer; where the device has no bf16 kernels (``precision.bf16_support``: an
AVX2-only CPU, where autocast would be emulated about 100x slower) the run trains in fp32 and the
log says so. Checkpoints (``<out>/last.pth``, ``<out>/best.pth``) are written atomically by
``model.checkpoint.save_checkpoint`` and load with ``load_model`` (``ctrlc calibrate
--checkpoint``).

The names below are importable from the package; each is loaded from its module when first used,
so ``ctrlc train --help`` and the config need no torch.
"""

from __future__ import annotations

from ..lazy import lazy_exports

_EXPORTS = {
    **dict.fromkeys(("DATA_DRIVEN_MODEL_FIELDS", "PRECISIONS", "RECIPES", "TrainConfig", "TrainError", "apply_overrides",
                     "config_from_dict", "train_command", "validate"), "train.config"),
    **dict.fromkeys(("CheckpointInfo", "EvalInfo", "SamplePreview", "StepInfo", "TrainResult"), "train.events"),
    **dict.fromkeys(("NonFiniteLossError", "Trainer", "resolve_backbone_weights", "standard_backbone_file", "train"),
                    "train.engine"),
    **dict.fromkeys(("TrainData", "build_data", "epoch_batches"), "train.loader"),
    **dict.fromkeys(("build_val_set", "validate_model"), "train.validation"),
    **dict.fromkeys(("load_resume_config", "resume_path", "run_files", "summarize_log"), "train.run_folder"),
}
__getattr__, __dir__ = lazy_exports(__name__, "ctrlc_core", _EXPORTS)
__all__ = sorted(_EXPORTS)
