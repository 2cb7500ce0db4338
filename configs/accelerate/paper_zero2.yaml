# accelerate config for the `paper` preset (paper, Appendix: 8 GPUs, global batch 64, bf16,
# DeepSpeed ZeRO-2, grad clip 1.0). Not runnable on the CPU machine: it needs CUDA GPUs and
# `pip install deepspeed` (deepspeed is not a dependency of fawam). Use:
#
#   accelerate launch --config_file configs/accelerate/paper_zero2.yaml -m fawam.train \
#       --stage video --preset paper --data data/demos --out runs/paper
#
# The trainer sets DeepSpeed's train_micro_batch_size_per_gpu to global batch / processes
# (64 / 8 = 8) itself, since it prepares no DataLoader; gradient clipping goes through
# accelerator.clip_grad_norm_ with the preset's value (1.0), the optimiser and warmup-constant
# schedule are the trainer's own (AdamW (0.9, 0.95), eps 1e-8, wd 1e-5, 1000 warmup steps).
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  deepspeed_config_file: configs/accelerate/zero2_bf16.json
  zero3_init_flag: false
machine_rank: 0
main_training_function: main
num_machines: 1
num_processes: 8
rdzv_backend: static
same_network: true
use_cpu: false
