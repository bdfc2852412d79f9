# N = 20,000, the paper's size, with the default preset (silica-0.76um): sph-sph, 1 replica, at
# the paper's 1.25 m/s step around the crossings the size series expects (v_fu ≈ 8.1, v_gr ≈ 8.6
# m/s at N = 6000, docs/size-study.md, `dustcollide docs size-study`): a measurement in place of
# the size law's extrapolation. The size series's seed, so it extends that series. Run with
# `--workers 1 --threads 2` (docs/calibration.md, `dustcollide docs calibration`: ≈ 1–1.4 h a
# run on two cores), or `--threads 1` beside another campaign (≈ 2 h). Early-stop window 20 µs, as
# for paper-20000-fitted.
name: paper-20000-default
material:
  preset: silica-0.76um
aggregates:
  n_grains: 20000
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities:
  search:
    range: [5.0, 12.5]
    initial: [7.5, 8.75, 10.0]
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
