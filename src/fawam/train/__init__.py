"""Training of stages 0-2 on `accelerate` (SPEC 2, 5): one trainer, a stage = a config
(StageConfig / TrainPreset, in the registry fawam.presets).

    data.py       image pool (stage 0), latent windows (stages 1-2), step-indexed global batches
    stages.py     what each stage builds, trains, freezes and saves
    trainer.py    the loop: accelerate, checkpoints, resume, progress bar, metrics.csv
    evaluate.py   held-out metrics of a trained run (world model vs copy-last, action/wrench MSE)
    cli_args.py   `fawam train ...`

Importing this package does not import torch (the CLI's --help stays fast).
"""
