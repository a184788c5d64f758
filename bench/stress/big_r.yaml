synth:
  duration: 5.0
  marker_radius: 0.0025
  seed: 32
