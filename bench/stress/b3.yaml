synth:
  duration: 5.0
  blur: true
  noise: true
  occlusion: true
  seed: 52
