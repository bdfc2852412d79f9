# Replica 0 of sph-sph at the full 49 us, without the early stop: the reference
# for what the early stop of campaigns/validation.yaml costs in accuracy and saves in time.
# Same material, seed and aggregates as validation.yaml (replica 0 derives the same seeds).
name: validation-fixed
material:
  preset: silica-0.76um
aggregates:
  n_grains: 300
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities: [2.5, 3.75, 5.0, 6.25, 7.5, 8.75, 10.0, 12.5, 15.0]
replicas: 1
run:
  dt: 50.0e-12
  duration: 49.0e-6
  checkpoint_interval: 5.0e-6
  output_interval: 0.5e-6
