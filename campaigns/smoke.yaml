# A real but tiny campaign: the whole pipeline end to end in well under a minute on two cores.
# 100 grains per aggregate is the smallest size whose 2.5 m/s collisions still grow (n_gr > 1);
# 4 us covers the collision, not the long cooling of the fused aggregate (the paper runs 200 us).
name: smoke
description: two geometries (one with an ellipsoid), three velocities, 100 grains per aggregate
material:
  preset: silica-0.76um
aggregates:
  n_grains: 100
  filling_factor: 0.24
  seed: 7
relaxation:
  drag_time: 20.0e-9
  drag_duration: 0.2e-6
  free_duration: 0.05e-6
geometries: [sph-sph, c-par-v]
velocities: [2.5, 10.0, 15.0]
replicas: 1
run:
  dt: 50.0e-12
  duration: 4.0e-6
  checkpoint_interval: 1.0e-6
  output_interval: 0.1e-6
  gap: 10.0e-9
