# sph-sph at a larger size, N = 1000 per aggregate: does the growth ratio scale with velocity
# alone, as the paper argues, or with size too? Duration scaled with the aggregate radius:
# 200 us x (1000/20000)^(1/3) = 74 us; the same early stop as validation.yaml.
name: validation-n1000
material:
  preset: silica-0.76um
aggregates:
  n_grains: 1000
  filling_factor: 0.24
  seed: 11
geometries: [sph-sph]
velocities: [2.5, 3.75, 5.0, 6.25, 7.5, 10.0, 15.0]
replicas: 1
run:
  dt: 50.0e-12
  duration: 74.0e-6
  checkpoint_interval: 5.0e-6
  output_interval: 0.5e-6
  early_stop:
    enabled: true
    window: 10.0e-6
