# paper-20000-fitted's fused runs again with a 60 µs early-stop window in place of 20 µs: at
# N = 20,000 a fused body held for 40 µs before it broke in two (the default preset at 8.75 m/s,
# docs/calibration.md, `dustcollide docs calibration`, step 4), so a 20 µs window can stop a run that would still break. Each run
# goes on from its paper-20000-fitted run's last checkpoint (the trajectory up to there does not
# depend on the window): plan, then `python docs/calibration/seed_checkpoints.py DB
# paper-20000-fitted paper-20000-fitted-window60`, then run with `--workers 1 --threads 2`
# (without the source run's folder, it runs from its first step).
# Fitted, not the paper's constants.
name: paper-20000-fitted-window60
material:
  preset: silica-0.76um-fitted
aggregates:
  n_grains: 20000
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities: [10.625]
replicas: 1
run:
  dt: 50.0e-12
  duration: 200.0e-6
  duration_reference_grains: 20000
  checkpoint_interval: 5.0e-6
  output_interval: 0.5e-6
  early_stop:
    enabled: true
    window: 60.0e-6
