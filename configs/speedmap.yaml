# Learned speed distribution map (stack/speedmap). Loaded with stack.speedmap.config.load_config.
model:
  s_max: 5.0              # m/s; speed bins (and commanded-speed layers) span [0, s_max]
  num_bins: 10            # B output speed bins
  family: kernel          # kernel | mlp (the paper's network) | histogram; docs/speed-model.md has the held-out comparison
  hidden_sizes: [64, 64]  # mlp: the paper's network, two ReLU layers of 64
  commanded_bins: 10      # histogram: commanded-speed bins over [0, s_max]
  concentration: 0.5      # histogram: Dirichlet pseudo-count per speed bin
  kernel_knots: 20        # kernel: commanded-speed knots over [0, s_max]
  ratio_bins: 30          # kernel: bins of realized / max(commanded, s_max/num_bins) over [0, ratio_max]
  ratio_max: 1.5
  kernel_bandwidths: [0.1, 0.2, 0.35, 0.5, 0.75, 1.0]   # m/s; chosen per class by the held-out NLL ...
  kernel_concentrations: [0.5, 2.0, 8.0, 32.0]          # ... with the pull toward the class's pooled PMF ...
  kernel_floors: [0.01, 0.1, 0.5]                       # ... and the pseudo-count per ratio bin
  stuck_ratio: 0.1        # kernel: ratio below this is stuck; its share is pooled over ...
  stall_bandwidths: [1.0] # ... this bandwidth (m/s; a list is chosen by held-out NLL; 0 = no pooling)

dataset:
  topic_suffix: /sim/speed     # bw/<robot>/sim/speed, any robot namespace
  min_commanded_speed: 0.1     # m/s; lower commands are stops (or reverse) and are dropped
  step_threshold: 0.3          # m/s; a larger command change between samples is a step
  settle_time: 1.0             # s dropped after a step or a gap (see stack/speedmap/dataset.py)
  max_gap: 0.25                # s; a longer silence on the topic also counts as a step
  reverse: clip                # clip | drop: negative realized speed → 0 m/s, or drop the sample

training:                 # epochs .. batch_size: the mlp's optimiser
  epochs: 10
  learning_rate: 0.005
  lr_schedule: cosine    # cosine (anneal to 0 over the run) | constant (the paper's plain Adam)
  batch_size: 64
  val_fraction: 0.2       # share of time blocks held out (early stopping, kernel smoothing choice)
  seed: 0
  split: blocks           # blocks: whole time blocks held out | random: random samples (the old split)
  block_s: 5.0            # s of one stream per block (a stall stays in the block it started in)
  stall_speed: 0.25       # m/s; realized below this and below stall_ratio × commanded is a stall ...
  stall_ratio: 0.5
  stall_event_s: 1.0      # s; a longer stall weighs as this much driving in total (0 = every sample weighs 1)
  early_stopping: true    # mlp: keep the epoch with the lowest held-out NLL ...
  patience: 3             # ... stop after this many epochs without a better one
  min_class_samples: 300  # bushwhack train warns below this many samples of a class (or with no stall events)

map:
  model_path: ""          # model file from `bushwhack train`
  num_layers: 10          # K layers; layer k uses commanded speed (k − 0.5)/K · s_max
  alpha: 0.1              # CVaR level (lower tail)
  beta: 0.5               # β·CVaR + (1 − β)·mean
  unknown_value: -1.0     # value of unknown cells; negative = unknown (0 m/s to the planner)
  input: probabilities    # probabilities: the exact mixture Σ_c P(c)·p(s | c) of the fused class posterior;
                          # labels: the most likely class per cell (the paper's; the ideal perception's)
  publish_distribution: false
  stall_memory_threshold: 0.5  # cells the mapping remembers a stall at (stall_memory ≥ this) → 0 m/s obstacles
  publish_hazard: true    # 'hazard@LO-HI' fields: the model's stall hazard (stalls/m) per layer, for the stall_hazard critic
  online_beta:            # β from speed surprise (docs/concepts/beyond-the-paper.md); every change is a ParamEvent
                          # (samples: control/wheel_cmd + estimation/state + the map's class there; no sim truth)
    enabled: false
    beta_min: 0.3         # β while realized speeds match the model (relaxes toward it)
    beta_max: 1.0         # β while they sit persistently in the model's lower tail
    tail: 0.1             # lower-tail level q: surprise = P(u < q), u = predicted CDF at the realized speed
    tau_s: 3.0            # s of driving: time constant of the tail-rate moving average r (starts at q)
    gain: 3.0             # target β = clamp(beta_min + gain·(r − q), beta_min, beta_max)
    rise_rate: 0.5        # β/s at most while raising β ...
    relax_rate: 0.05      # ... and while relaxing it
    step: 0.02            # β is set (a ParamEvent) when it moved by at least this, or reached a bound
    min_commanded_speed: 0.3   # m/s; samples with slower commands are skipped
    max_yaw_rate: 1.5     # rad/s; samples with harder commanded turns are skipped (skid-steer scrub, not terrain)
    response_time_s: 0.4  # s; commanded speed low-passed with this (vehicle response) picks the layer
    max_dt_s: 0.1         # s; a longer gap between used samples weighs as this much
  adaptation:             # Dirichlet posterior per (layer, class), learned PMF as prior mean (stack/speedmap/adaptation.py)
    enabled: false
    prior_strength_s: 10.0        # s of driving the learned PMF is worth (pseudo-counts, in seconds)
    unseen_prior_strength_s: 2.0  # s; classes the model never saw start as the slowest known class
    min_commanded_speed: 0.3      # m/s; slower commands are skipped
    max_yaw_rate: 1.5             # rad/s; harder commanded turns are skipped
    response_time_s: 0.4          # s; low-pass of the command that picks the layer
    transient_speed: 0.5          # m/s; |command − low-passed| above this (accelerating) is skipped
    max_dt_s: 0.1                 # s; a sample weighs its gap to the previous one, at most this
  ood:                    # out-of-distribution terrain (stack/speedmap/ood.py)
    enabled: true         # classes the model never saw → fallback, marked in the map's "ood" field
    min_samples: 0        # training samples a (class, commanded-speed layer) pair needs; 0 = no check
    fallback_speed: null  # m/s for OOD cells (capped at the layer's commanded speed); null = unknown_value
    unseen_as: ""         # enabled: false → unseen classes read as this model class ("" = the first: dirt)
