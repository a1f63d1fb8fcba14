# Learned speed distribution map (stack/speedmap). Loaded with stack.speedmap.config.load_config.
model:
  s_max: 5.0              # m/s; speed bins (and commanded-speed layers) span [0, s_max]
  num_bins: 10            # B output speed bins
  hidden_sizes: [64, 64]  # the paper's network: two ReLU layers of 64

dataset:
  topic_suffix: /sim/speed     # bw/<robot>/sim/speed, any robot namespace
  min_commanded_speed: 0.1     # m/s; lower commands are stops (or reverse) and are dropped
  step_threshold: 0.3          # m/s; a larger command change between samples is a step
  settle_time: 1.0             # s dropped after a step or a gap (see stack/speedmap/dataset.py)
  max_gap: 0.25                # s; a longer silence on the topic also counts as a step
  reverse: clip                # clip | drop: negative realized speed → 0 m/s, or drop the sample

training:
  epochs: 10
  learning_rate: 0.005
  lr_schedule: cosine    # cosine (anneal to 0 over the run) | constant (the paper's plain Adam)
  batch_size: 64
  val_fraction: 0.2
  seed: 0

map:
  model_path: ""          # model file from `bushwhack train`
  num_layers: 10          # K layers; layer k uses commanded speed (k − 0.5)/K · s_max
  alpha: 0.1              # CVaR level (lower tail)
  beta: 0.5               # β·CVaR + (1 − β)·mean
  unknown_value: -1.0     # value of unknown cells; negative = unknown (0 m/s to the planner)
  publish_distribution: false
