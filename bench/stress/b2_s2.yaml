model:
  path: data/models/mediapipe.ply
synth:
  duration: 5.0
  fast: true
  blur: true
  noise: true
  seed: 96913
