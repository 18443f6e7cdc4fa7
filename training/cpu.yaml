# What converges on 2 CPU cores in 10-20 minutes on a few hundred crops (the demo's
# recipe): smaller networks and clouds, 64-pixel render crops, fewer epochs.
name: cpu
seed: 0
data:
  num_points: 512
  min_pixels: 64
  batch_size: 8
  val_fraction: 0.1
  val_max_items: 32
deform:
  model:
    channels: [32, 32, 64, 64, 128]
    neighbours: 10
    observed_points: 512
    proj_len: 32
    head: [128, 64]
  optim: {lr: 1.0e-3, epochs: 8, halve_every: 3, checkpoint_every: 20}
  surface_points: 1024
register:
  model:
    backbone:
      centres: [128, 32]
      radii: [0.15, 0.3]
      groups: [16, 16]
      widths: [[32, 64], [64, 128], [128, 128]]
      propagation: [[128], [64], [64]]
    feature_dim: 64
    mesh_points: 512
    observed_points: 512
    proj_len: 32
    k: 200
    train_groups: 10
    train_group_size: 20
    test_groups: 100
    test_group_size: 4
  optim: {lr: 2.0e-4, epochs: 6, halve_every: 3, checkpoint_every: 20}
  render: {renderer: mitsuba, spp: 1, window: 64}
  mesh_points: 512
