synth:
  duration: 5.0
  roll_deg: -30.0
  fast: true
  blur: true
  seed: 72
