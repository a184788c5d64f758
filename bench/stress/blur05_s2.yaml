synth:
  duration: 5.0
  fast: true
  blur: true
  seed: 921470
