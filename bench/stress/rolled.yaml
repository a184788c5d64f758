synth:
  duration: 5.0
  roll_deg: 25.0
  noise: true
  seed: 71
