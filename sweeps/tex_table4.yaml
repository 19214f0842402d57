# TEX-Drive Table 4 (and Tables 2, 3, Fig. 4 from the same runs): the seven rows x 3 seeds,
# each job = train + closed-loop evaluation (drivelab.commands.pipeline), one result.json per job.
#   make ablation SCALE=small        # = the three commands below
#   python -m drivelab.pipeline --config-dir sweeps --config-name tex_table4 scale=small
#   python -m drivelab.report sweeps/tex_table4.yaml --scale small
# Re-runnable: finished jobs are skipped, killed ones resume from last.ckpt. On a cluster add
# hydra/launcher=slurm (or ray_cluster: docs/scaling.md); seed=... for more seeds.
defaults:
  - train
  - base/imitation  # what the studies share (sweeps/base/imitation.yaml)
  - _self_

task_name: tex_table4

hydra:
  sweep:
    subdir: ${hydra:runtime.choices.experiment}/seed_${seed}  # one folder per swept point (no "=": paths stay valid override values)
  sweeper:
    params:
      experiment: >-
        tex_table4/none_single,tex_table4/none_moe,tex_table4/none_emoe,tex_table4/tp_single,tex_table4/ktp_single,tex_table4/tp_moe,tex_table4/ktp_emoe
      seed: 0,1,2

# Read by `python -m drivelab.report` only (the jobs ignore it).
report:
  runs: outputs/sweeps/tex_table4-{scale}
  command: make ablation SCALE={scale}
  tables:
    table4:
      kind: ablation
      title: "TEX-Drive Table 4: component ablation (DS, SR %, Multi-Ability %; mean, std, 95% CI over seeds)"
      out: results/tex_table4
      label_columns: [ktp, emoe]
      # paired DS differences (same training seeds, same evaluation episodes): the full model
      # minus every other row, two-stage bootstrap CI (drivelab.stats.paired_bootstrap)
      reference: {experiment: tex_table4/ktp_emoe}
      bootstrap: {resamples: 10000, seed: 0}
      rows:  # label: the row's name in the paired-difference lines under the table
        - {experiment: tex_table4/none_single, label: "no history + single", ktp: "✗", emoe: "✗", paper: {ds: 53.77, sr: 21.81, ma: 19.59}}
        - {experiment: tex_table4/none_moe, label: "no history + MoE", ktp: "✗", emoe: MoE, paper: {ds: 55.15, sr: 26.81, ma: 21.37}}
        - {experiment: tex_table4/none_emoe, label: "no history + E-MoE", ktp: "✗", emoe: "✓", paper: {ds: 61.72, sr: 33.18, ma: 37.14}}
        - {experiment: tex_table4/tp_single, label: "TP + single", ktp: TP, emoe: "✗", paper: {ds: 57.86, sr: 25.00, ma: 20.83}}
        - {experiment: tex_table4/ktp_single, label: "KTP + single", ktp: "✓", emoe: "✗", paper: {ds: 62.74, sr: 34.38, ma: 40.09}}
        - {experiment: tex_table4/tp_moe, label: "TP + MoE", ktp: TP, emoe: MoE, paper: {ds: 58.27, sr: 31.25, ma: 33.59}}
        - {experiment: tex_table4/ktp_emoe, label: "KTP + E-MoE", ktp: "✓", emoe: "✓", paper: {ds: 68.22, sr: 40.62, ma: 45.09}}
      # one component against another with the rest fixed, paired the same way (the paper's
      # claims: history > none, KTP > TP, E-MoE > MoE > single decoder)
      contrasts:
        - {label: "TP − no history (single decoder)", a: {experiment: tex_table4/tp_single}, b: {experiment: tex_table4/none_single}}
        - {label: "KTP − no history (single decoder)", a: {experiment: tex_table4/ktp_single}, b: {experiment: tex_table4/none_single}}
        - {label: "KTP − TP (single decoder)", a: {experiment: tex_table4/ktp_single}, b: {experiment: tex_table4/tp_single}}
        - {label: "MoE − single (no history)", a: {experiment: tex_table4/none_moe}, b: {experiment: tex_table4/none_single}}
        - {label: "E-MoE − single (no history)", a: {experiment: tex_table4/none_emoe}, b: {experiment: tex_table4/none_single}}
        - {label: "E-MoE − MoE (no history)", a: {experiment: tex_table4/none_emoe}, b: {experiment: tex_table4/none_moe}}
        - {label: "MoE − single (TP)", a: {experiment: tex_table4/tp_moe}, b: {experiment: tex_table4/tp_single}}

    table2:
      kind: abilities
      title: "TEX-Drive Table 2: success rate per ability (%) and their mean"
      out: results/tex_table2
      label_columns: [method]
      # paper_*: the paper's Table 2 (Merging, Overtaking, Em-Brake, Give Way, Traffic Sign,
      # Mean: drivelab.sim.base.ABILITIES' order) gives TEX-Drive's row only; TP + MoE's mean
      # is its Multi-Ability in Table 4 (the same mean: TEX-Drive's 45.09 is in both)
      rows:
        - {experiment: tex_table4/tp_moe, method: TP + MoE, paper: {mean: 33.59}}
        - experiment: tex_table4/ktp_emoe
          method: KTP + E-MoE
          paper: {merging: 32.22, overtaking: 37.50, emergency_brake: 50.00, give_way: 50.00, traffic_sign: 55.77, mean: 45.09}
    table3:
      kind: specialization
      title: "TEX-Drive Table 3: expert specialisation (normalised entropies, persistence in planning steps)"
      out: results/tex_table3
      label_columns: [method]
      rows:
        - {experiment: tex_table4/tp_moe, method: TP + MoE, paper: {routing_entropy: 0.78, temporal_persistence: 1.9, utilization_entropy: 0.83}}
        - {experiment: tex_table4/ktp_emoe, method: KTP + E-MoE, paper: {routing_entropy: 0.49, temporal_persistence: 4.8, utilization_entropy: 0.61}}
        # variants of the full model (make routing, sweeps/tex_table3.yaml): what moves the router
        - {experiment: tex_table3/emoe_tau05, method: "KTP + E-MoE, tau 0.5"}
        - {experiment: tex_table3/emoe_balance, method: "KTP + E-MoE, + balance 0.01"}
        - {experiment: tex_table3/emoe_mu001, method: "KTP + E-MoE, mu 0.01"}
        - {experiment: tex_table3/emoe_restart, method: "KTP + E-MoE, restart 50"}
    table3_ds:
      kind: ablation
      title: "TEX-Drive Table 3 variants: does the router change how the full model drives? (mean, std, 95% CI over seeds)"
      out: results/tex_table3
      file: variants
      label_columns: [method]
      reference: {experiment: tex_table4/ktp_emoe}
      bootstrap: {resamples: 10000, seed: 0}
      rows:
        - {experiment: tex_table4/ktp_emoe, method: "KTP + E-MoE (the paper's mechanism)", label: "KTP + E-MoE"}
        - {experiment: tex_table3/emoe_tau05, method: "tau 0.5", label: "tau 0.5"}
        - {experiment: tex_table3/emoe_balance, method: "+ balance 0.01", label: "+ balance 0.01"}
        - {experiment: tex_table3/emoe_mu001, method: "mu 0.01", label: "mu 0.01"}
        - {experiment: tex_table3/emoe_restart, method: "restart 50", label: "restart 50"}
  routing_figures:
    out: results/tex_fig4
    seed: 0
    turn_rate: 0.15     # rad/s: above it a step is "turning"
    brake_decel: 1.0    # m/s^2: decelerating faster is "braking"
    episodes: [intersection-100000, roundabout-100000, cut_in-100000, main_road_merge-100000]
    rows:
      - {experiment: tex_table4/ktp_emoe, label: KTP + E-MoE}
      - {experiment: tex_table4/tp_moe, label: TP + MoE}
