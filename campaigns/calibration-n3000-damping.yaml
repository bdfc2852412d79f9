# Calibration step 2b (docs/calibration.md, `dustcollide docs calibration`): the added mechanism,
# tangential damping at ζ = 1, on top of step 2's constants (A = 55.6 Pa s, ξ_r,crit = 32 Å; all
# fitted, not the paper's) at the settled size N = 3000, sph-sph, 2 replicas, by search at
# 0.5 m/s. The seeds and first round of calibration-n3000 (the same built aggregates), so the two
# curves differ only by ζ. About 4–5 core-hours.
name: calibration-n3000-damping
material:
  preset: silica-0.76um
  overrides:
    normal_damping: 55.6
    rolling_critical_displacement: 3.2e-9
    tangential_damping: 1.0
aggregates:
  n_grains: 3000
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities:
  search:
    range: [7.5, 20.0]
    initial: [7.5, 10.0, 12.5, 15.0, 17.5, 20.0]
    tolerance: 0.5
    max_rounds: 6
replicas: 2
run:
  dt: 50.0e-12
  duration: 200.0e-6
  duration_reference_grains: 20000
  checkpoint_interval: 5.0e-6
  output_interval: 0.5e-6
  early_stop:
    enabled: true
    window: 10.0e-6
