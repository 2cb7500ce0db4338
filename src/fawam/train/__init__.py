"""Training of stages 0-3 on `accelerate` (SPEC 2, 5): one trainer, a stage = a config
(StageConfig, in the registry fawam.presets).

    table.py      the stage table, name -> builder (and its policy type, budget, run directory):
                  what `fawam train --stage`, reproduce and the trainer read
    data.py       image pool (stage 0), latent windows (stages 1-2), corrector tensors (stage 3),
                  step-indexed global and balanced batches
    stages.py     what each of stages 0-2 builds, trains, freezes and saves; the latent windows
                  stages 1-2 and the VLAs share
    residual.py   stage 3: the residual corrector on intervention episodes
    vla.py        the VLA baselines (pi0.5-, ForceVLA-, TA-VLA-style) on stage 0's latents
    trainer.py    the loop: accelerate, checkpoints, resume, progress bar, metrics.csv
    resume.py     what a resume reads: the step checkpoints, checked, their RNG state, the time
                  trained before; SIGTERM's stop with a checkpoint of the step under way
    evaluate.py   held-out metrics of a trained run (world model vs copy-last, action/wrench MSE)
    command.py    `fawam train ...`: its options (fields of TrainCommand), run by the stage table

Importing this package does not import torch (the CLI's --help stays fast).
"""
