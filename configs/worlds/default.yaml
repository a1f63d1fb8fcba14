# Default off-road world: 120 m x 60 m, world frame x in [0, 120], y in [0, 60].
#  - train area (x 0..55): smooth random vegetation blobs on dirt, for the data-collection driver.
#  - dirt buffer (x 55..64).
#  - test area (x 64..120): four vegetation blocks separated by dirt corridors, so that a min-time
#    planner chooses between a straight path through vegetation and a longer path on dirt.
# Bushes stand on vegetation; a quarter are rigid (stop the robot), the rest drag it (soft).
name: default
size: [120.0, 60.0]
classes: [dirt, vegetation]          # label = index; -1 = unknown (reserved)
areas:                               # [xmin, ymin, xmax, ymax]
  train: [0.0, 0.0, 55.0, 60.0]
  test: [64.0, 0.0, 120.0, 60.0]
spawn: [27.5, 30.0, 0.0]             # data-collection start pose (x, y, yaw)
terrain:
  resolution: 1.0
  relief_amplitude: 0.3
  relief_wavelength: 30.0
  relief_components: 6
  friction: 0.9
ground:
  resolution: 0.5
  base: dirt
  regions:
    - {fill: vegetation, shape: noise, area: train, fraction: 0.5, scale: 8.0}
    - {fill: vegetation, shape: rect, bounds: [68.0, 4.0, 89.0, 27.0]}
    - {fill: vegetation, shape: rect, bounds: [95.0, 4.0, 116.0, 27.0]}
    - {fill: vegetation, shape: rect, bounds: [68.0, 33.0, 89.0, 56.0]}
    - {fill: vegetation, shape: rect, bounds: [95.0, 33.0, 116.0, 56.0]}
ground_physics:                      # resistance of open ground: F = -(linear + quadratic*|v|) v
  dirt: {drag_linear: 0.0, drag_quadratic: 0.0}
  vegetation: {drag_linear: 150.0, drag_quadratic: 0.0}
bushes:
  on_classes: [vegetation]
  label: vegetation
  density: 0.10                      # per m^2 of vegetation
  radius: [0.4, 0.8]
  height: [0.8, 1.6]
  min_gap: 0.2
  rigid_fraction: 0.25
  soft_drag_linear: [100.0, 250.0]     # N·s/m; `bushwhack world physics` measures it against traction
  soft_drag_quadratic: [0.0, 10.0]
  engage_depth: 0.3
  keep_clear: 3.0
  edge_margin: 1.0                   # bushes stand fully inside vegetation: touching one means being over vegetation
routes:                              # start [x, y, yaw] and goal [x, y], all on dirt in the test area
  - {name: sw_block, start: [66.0, 8.0, 0.679], goal: [92.0, 29.0]}
  - {name: se_block, start: [92.0, 2.0, 0.724], goal: [118.0, 25.0]}
  - {name: nw_block, start: [66.0, 52.0, -0.679], goal: [92.0, 31.0]}
  - {name: ne_block, start: [92.0, 58.0, -0.702], goal: [118.0, 36.0]}
  - {name: cross_south, start: [66.0, 30.0, -0.702], goal: [92.0, 8.0]}
  - {name: corridor, start: [66.0, 30.0, 0.0], goal: [100.0, 30.0]}
  - {name: ne_cross, start: [92.0, 31.0, 0.724], goal: [118.0, 54.0]}   # 34.7 m
  - {name: sw_reverse, start: [92.0, 29.0, -2.462], goal: [66.0, 8.0]}   # 33.4 m
  - {name: se_reverse, start: [118.0, 25.0, -2.417], goal: [92.0, 2.0]}   # 34.7 m
  - {name: east_cross, start: [92.0, 30.0, -0.702], goal: [118.0, 8.0]}   # 34.1 m
  - {name: nw_reverse, start: [92.0, 31.0, 2.462], goal: [66.0, 52.0]}   # 33.4 m
