# Calibration step 3, held out (docs/calibration.md, `dustcollide docs calibration`): the fitted
# preset (silica-0.76um-fitted: fitted, not the paper's) on what it was not fitted to, the geometry
# effect, at the settled size N = 3000, 2 replicas, v_fu and v_gr by search at 0.5 m/s. sph-sph's
# curve is calibration-n3000's (the same constants and seeds); τ, the large-fragment mass and the
# monomers come from the 15 m/s runs. The initial round is 40 runs (≈ 4–5 core-hours); all rounds
# ≈ 12–18 core-hours.
name: calibration-geometry-3000
material:
  preset: silica-0.76um-fitted
aggregates:
  n_grains: 3000
  filling_factor: 0.24
  seed: 11
geometries: [c1-par-v-perp-c2, c1-perp-c2-perp-v, c1-par-c2-perp-v, c-par-v]
velocities:
  search:
    range: [2.5, 17.5]
    initial: [5.0, 7.5, 10.0, 12.5, 15.0]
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
