track: B
laps: 2
grid:
  controller: [pp, cl]
  steering: [kinematic]
  velocity: [raceline, fbga]
  ggv: [nominal]
  lookahead_scale: [0.9, 1.0, 1.1]
plants: 512
seed: 0
batch: auto
