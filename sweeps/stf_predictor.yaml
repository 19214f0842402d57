# STF-SAC's trajectory-prediction tables (Luo, Sun & Hong 2024, Sec. 3.1; docs/results-stf.md):
# STF and its BiLSTM, Transformer-encoder and EGCN baselines x 5 seeds; each job trains one
# predictor on the train episodes of both splits and scores it on their test episodes
# (drivelab_stf.predictor_train: result.json, checkpoints/predictor.ckpt), then the report.
#   make stf-predictor SCALE=small     # = the sweep + timing alone + the report
#   python -m drivelab_stf.predictor_train --config-dir sweeps --config-name stf_predictor scale=small
#   python -m drivelab_stf.predictor_timing --runs outputs/sweeps/stf_predictor-small
#   python -m drivelab.report sweeps/stf_predictor.yaml --scale small
# Re-runnable: a finished job (its result.json carries its config hash) is skipped.
defaults:
  - predictor_train                       # plugins/drivelab-stf/src/drivelab_stf/conf/
  - base/study  # what the studies share (sweeps/base/study.yaml)
  - _self_

task_name: stf_predictor

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.predictor}/seed_${seed}
  sweeper:
    params:
      predictor: stf,bilstm,transformer,egcn
      seed: 0,1,2,3,4

# Read by `python -m drivelab.report` only (the jobs ignore it).
report:
  runs: outputs/sweeps/stf_predictor-{scale}
  command: make stf-predictor SCALE={scale}
  tables:
    prediction:
      kind: ablation
      closed_loop: false
      title: "STF-SAC prediction table: ADE / FDE (m) of the target over 2 s on the test episodes (mean, std, 95% CI over seeds); paper_*: US101 beside our highway split, Lankershim beside our intersection split"
      out: results/stf_predictor
      file: prediction
      digits: 3
      label_columns: [model]
      metrics:
        - {column: ade_highway, path: test.highway.ade}
        - {column: fde_highway, path: test.highway.fde}
        - {column: ade_intersection, path: test.intersection.ade}
        - {column: fde_intersection, path: test.intersection.fde}
      rows:  # the paper's Table: ADE / FDE (m) on US101 and Lankershim, parameter count
        - {select: {predictor: bilstm}, model: BiLSTM, paper: {ade_highway: 0.74, fde_highway: 1.29, ade_intersection: 0.92, fde_intersection: 1.85, params: 83770}}
        - {select: {predictor: transformer}, model: Transformer encoder, paper: {ade_highway: 1.68, fde_highway: 3.46, ade_intersection: 2.73, fde_intersection: 4.60, params: 3987373}}
        - {select: {predictor: egcn}, model: EGCN, paper: {ade_highway: 0.61, fde_highway: 1.48, ade_intersection: 0.63, fde_intersection: 1.24, params: 556448}}
        - {select: {predictor: stf}, model: STF (ours), paper: {ade_highway: 0.33, fde_highway: 0.84, ade_intersection: 0.42, fde_intersection: 0.89, params: 600800}}
        # not in the paper: constant-velocity extrapolation of the same test scenes (each
        # job's result.json variants.constant_velocity; the same numbers for every seed)
        - {select: {predictor: stf}, variant: constant_velocity, model: Constant velocity (reference)}
      contrasts:  # paired by training seed: the paper's claim that STF beats each baseline
        - {label: "STF − BiLSTM", a: {select: {predictor: stf}}, b: {select: {predictor: bilstm}}}
        - {label: "STF − Transformer", a: {select: {predictor: stf}}, b: {select: {predictor: transformer}}}
        - {label: "STF − EGCN", a: {select: {predictor: stf}}, b: {select: {predictor: egcn}}}
    cost:
      kind: ablation
      closed_loop: false
      title: "STF-SAC cost table: parameters (K), MFLOPs at batch 1 of one scene (torch.utils.flop_counter, LSTM and CPU attention kernels added), median inference time (ms, batch 1, one thread, this machine's CPU)"
      out: results/stf_predictor
      file: cost
      digits: 2
      label_columns: [model]
      metrics:
        - {column: params_k, path: params, scale: 1.0e-3}
        - {column: mflops, path: flops, scale: 1.0e-6}
        # timed again after the sweep, one job at a time (drivelab_stf.predictor_timing)
        - {column: ms, path: inference_ms, file: timing.json}
        - {column: ms_in_sweep, path: inference_ms}  # timed inside the job, 2 jobs running
      rows:  # the paper's Table 2 (its parameter counts differ from the ADE table's)
        - {select: {predictor: bilstm}, model: BiLSTM, paper: {params_k: 83.27, mflops: 6.97, ms: 3.5}}
        - {select: {predictor: transformer}, model: Transformer encoder, paper: {params_k: 42.17, mflops: 16.73, ms: 7.14}}
        - {select: {predictor: egcn}, model: EGCN, paper: {params_k: 203.3, mflops: 428.97, ms: 22.4}}
        - {select: {predictor: stf}, model: STF (ours), paper: {params_k: 271.764, mflops: 106.82, ms: 3.7}}
