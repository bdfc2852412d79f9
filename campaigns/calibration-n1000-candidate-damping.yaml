# Calibration step 1c (docs/calibration.md, `dustcollide docs calibration`): the added mechanism,
# tangential damping at ζ = 1, on top of the candidate point of step 1 (A = 55.6 Pa s,
# ξ_r,crit = 32 Å; fitted, not the paper's), at N = 1000, sph-sph, 2 replicas. Its curve without
# the damping is calibration-n1000-rolling's at A = 55.6 Pa s (same seeds, same aggregates).
# About 1 core-hour.
name: calibration-n1000-candidate-damping
material:
  preset: silica-0.76um
  overrides:
    normal_damping: 55.6
    rolling_critical_displacement: 3.2e-9
    tangential_damping: 1.0
aggregates:
  n_grains: 1000
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities:
  search:
    range: [5.0, 20.0]
    initial: [5.0, 7.5, 10.0, 12.5, 15.0, 20.0]
    tolerance: 0.25
    max_rounds: 8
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
