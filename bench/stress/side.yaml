synth:
  duration: 5.0
  azimuth_deg: 25.0
  elevation_deg: -10.0
  seed: 38
