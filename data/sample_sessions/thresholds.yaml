# `make regress`: upper limits per session and metric (lipanim.sessions.METRICS), each about
# 1.25x what the pipeline measured when the limit was set (2026-12-13, session 2: sessions
# regenerated with stickers centred on their markers and the jaw opening down and back).
# Tighten as stages improve; a value above its limit is a regression (exit code 1).
clean:
  track_rmse_px: 0.6
  identity_swaps: 5
  lift_mean_mm: 0.35
  interp_mean_mm: 0.74
  interp_max_mm: 6.9
  mesh_mean_mm: 0.29
noisy:
  track_rmse_px: 0.55
  identity_swaps: 4
  lift_mean_mm: 0.39
  interp_mean_mm: 0.68
  interp_max_mm: 4.8
  mesh_mean_mm: 0.27
hard:
  track_rmse_px: 1.12
  identity_swaps: 17
  lift_mean_mm: 0.83
  interp_mean_mm: 1.5
  interp_max_mm: 13.1
  mesh_mean_mm: 0.62
