# The paper's whole study (Bandyopadhyay & Urbassek, Sci. Rep. 13, 2023): 8 geometries x 9
# velocities, N = 20,000 grains per aggregate, filling factor 0.24, 200 us at 50 ps.
# About 1.6e11 grain-steps per run; see README for the cost.
name: paper
material:
  preset: silica-0.76um
aggregates:
  n_grains: 20000
  filling_factor: 0.24
  seed: 1
geometries: [sph-sph, c-perp-v, c-45-v, c-par-v, c1-par-c2-par-v, c1-par-c2-perp-v,
             c1-par-v-perp-c2, c1-perp-c2-perp-v]
velocities: [2.5, 3.75, 5.0, 6.25, 7.5, 8.75, 10.0, 12.5, 15.0]
replicas: 1
run:
  dt: 50.0e-12
  duration: 200.0e-6
  checkpoint_interval: 5.0e-6
  output_interval: 1.0e-6
