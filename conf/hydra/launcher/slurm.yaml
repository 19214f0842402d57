# SLURM through submitit (pip install -e ".[slurm]"): the sweep becomes one job array, one
# array task per sweep job; the submitting command waits for them, and each job writes its
# own run dir, as on one machine.
#   make ablation SCALE=paper ARGS="hydra/launcher=slurm hydra.launcher.partition=gpu"
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_table4 scale=paper \
#     hydra/launcher=slurm hydra.launcher.partition=gpu hydra.launcher.timeout_min=720
# The checkout, its .venv and outputs/ (and data/) must be on a file system the nodes share.
# Every key below is sbatch's (see `man sbatch`); the rest of submitit's: hydra.launcher.*.
defaults:
  - submitit_slurm  # hydra-submitit-launcher's schema: a misspelt key is an error

partition: null        # --partition (null: the cluster's default partition)
account: null          # --account, where the cluster bills by account
qos: null              # --qos
gpus_per_task: 1       # --gpus-per-task: one GPU per training job (0 on a CPU-only partition)
cpus_per_task: 8       # --cpus-per-task: DataLoader workers and closed-loop episode workers
                       # (drivelab's `workers` default counts the cores the job was given)
mem_gb: 32             # --mem per node, in GB
timeout_min: 240       # --time, in minutes, per job
array_parallelism: 32  # at most this many jobs of the sweep run at once (--array=...%N)
tasks_per_node: 1      # trainer=ddp trainer.devices=N on one node: N (one task per GPU)
nodes: 1
setup: []              # shell lines in the batch script before srun, e.g.
                       # ["module load cuda/12.4", "source .venv/bin/activate"]
# The time limit (and pre-emption, where the cluster sends the user signal then:
# PreemptParameters=send_user_signal): SLURM sends SIGUSR1 120 s before it stops the job.
# Lightning's SLURM environment (the job runs under srun, so Lightning detects SLURM) handles
# it: it saves hpc_ckpt_<n>.ckpt in the run dir and calls `scontrol requeue`; the requeued
# job runs the same sweep job again, which resumes from the newer of that checkpoint and
# checkpoints/last.ckpt (drivelab.commands.train; docs/scaling.md). submitit's own requeue
# (max_num_timeout, on SIGUSR2) stays off, so only Lightning requeues.
max_num_timeout: 0
additional_parameters:
  signal: USR1@120     # replaces submitit's USR2@<signal_delay_s>
  requeue: true        # --requeue: the job may be requeued (needed by scontrol requeue)
