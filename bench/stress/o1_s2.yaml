synth:
  duration: 5.0
  fast: true
  extreme: true
  occlusion: true
  seed: 928844
