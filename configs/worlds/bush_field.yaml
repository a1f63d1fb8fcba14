# Calibration world: a dirt strip (x 0..20) then a large vegetation field with sparse, isolated bushes.
# Used by the tests and the benchmark to measure soft/rigid bush behaviour one bush at a time.
name: bush_field
size: [100.0, 40.0]
classes: [dirt, vegetation]
areas:
  train: [0.0, 0.0, 50.0, 40.0]
  test: [50.0, 0.0, 100.0, 40.0]
spawn: [10.0, 20.0, 0.0]
terrain: {resolution: 1.0, relief_amplitude: 0.2, relief_wavelength: 30.0}
ground:
  resolution: 0.5
  base: dirt
  regions:
    - {fill: vegetation, shape: rect, bounds: [20.0, 0.0, 100.0, 40.0]}
ground_physics:
  dirt: {drag_linear: 0.0}
  vegetation: {drag_linear: 150.0}
bushes:
  density: 0.02
  min_gap: 4.0
