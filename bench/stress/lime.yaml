synth:
  duration: 5.0
  marker_color: '#60e000'
  seed: 35
