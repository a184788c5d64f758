synth:
  duration: 5.0
  noise: true
  noise_sigma: 10.0
  crf: 28
  seed: 39
