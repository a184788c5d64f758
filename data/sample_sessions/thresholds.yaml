# `make regress`: upper limits per session and metric (lipanim.sessions.METRICS), each about
# 1.25x what the pipeline measured when the limit was set (2026-12-13). Tighten as stages
# improve; a value above its limit is a regression (exit code 1).
clean:
  track_rmse_px: 1.8
  identity_swaps: 12
  lift_mean_mm: 2.6
  interp_mean_mm: 2.7
  interp_max_mm: 11
  mesh_mean_mm: 1.0
noisy:
  track_rmse_px: 2.0
  identity_swaps: 14
  lift_mean_mm: 2.6
  interp_mean_mm: 2.8
  interp_max_mm: 12
  mesh_mean_mm: 1.1
hard:
  track_rmse_px: 10
  identity_swaps: 75
  lift_mean_mm: 2.3
  interp_mean_mm: 4.4
  interp_max_mm: 34
  mesh_mean_mm: 1.8
