# N = 20,000, the paper's size, with the fitted preset (silica-0.76um-fitted: fitted, not the
# paper's; docs/calibration.md, `dustcollide docs calibration`): sph-sph, 1 replica, by search at
# the paper's 1.25 m/s step: are v_fu and v_gr within one step of the paper's 11.5 and 15 m/s?
# The size series's seed. Run with `--workers 1 --threads 2` (≈ 1–1.4 h a run on two cores), or
# `--threads 1` beside another campaign (≈ 2 h); the first round is 3 runs, all rounds ≈ 4–5, at
# most 7. Early-stop window 20 µs, twice the size study's (docs/calibration.md, step 4).
name: paper-20000-fitted
material:
  preset: silica-0.76um-fitted
aggregates:
  n_grains: 20000
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities:
  search:
    range: [7.5, 17.5]
    initial: [10.0, 12.5, 15.0]
    tolerance: 1.25
    max_rounds: 3
replicas: 1
run:
  dt: 50.0e-12
  duration: 200.0e-6
  duration_reference_grains: 20000
  checkpoint_interval: 5.0e-6
  output_interval: 0.5e-6
  early_stop:
    enabled: true
    window: 20.0e-6
