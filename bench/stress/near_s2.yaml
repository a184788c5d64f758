synth:
  duration: 5.0
  distance: 0.08
  seed: 917892
