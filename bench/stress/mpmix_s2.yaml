model:
  path: data/models/mediapipe.ply
synth:
  duration: 5.0
  noise: true
  blur: true
  occlusion: true
  extreme: true
  seed: 928828
