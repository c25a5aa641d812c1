# A small, fast city for tests and CPU experiments (the training sampler's default city).
city:
  blocks_x: 4
  blocks_y: 4
camera:
  height: 96
  width: 320
