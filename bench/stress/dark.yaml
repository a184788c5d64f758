synth:
  duration: 5.0
  skin: '#8d5524'
  light: 2.0
  seed: 33
