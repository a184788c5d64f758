synth:
  duration: 5.0
  marker_color: '#30b050'
  seed: 34
