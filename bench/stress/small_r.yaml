synth:
  duration: 5.0
  marker_radius: 0.0010
  seed: 31
