synth:
  duration: 5.0
  light: 1.2
  ambient: 0.2
  seed: 42
