synth:
  duration: 5.0
  distance: 0.2
  seed: 37
