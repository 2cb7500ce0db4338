# Two DDP processes on one CPU machine (gloo): what benchmarks/train_small.sh and the DDP test use.
# (accelerate's --cpu flag launches a single process; --multi_gpu goes through torchrun, and the
# trainer's Accelerator(cpu=True) then joins the processes with gloo.)
#   accelerate launch --config_file configs/accelerate/cpu_ddp_2proc.yaml -m fawam.train --stage ...
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 2
machine_rank: 0
main_process_port: 29650
mixed_precision: 'no'
dynamo_backend: 'NO'
use_cpu: false
