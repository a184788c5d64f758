# `make regress`: upper limits per session and metric (lipanim.sessions.METRICS), each about
# 1.25x what the pipeline measured when the limit was set (2026-12-13; interp_mean_mm on
# clean is issue 6's goal, 1 mm). Tighten as stages improve; a value above its limit is a
# regression (exit code 1).
clean:
  track_rmse_px: 1.85
  identity_swaps: 7
  lift_mean_mm: 0.55
  interp_mean_mm: 1.0
  interp_max_mm: 5.8
  mesh_mean_mm: 0.37
noisy:
  track_rmse_px: 1.9
  identity_swaps: 7
  lift_mean_mm: 0.57
  interp_mean_mm: 0.78
  interp_max_mm: 9.7
  mesh_mean_mm: 0.31
hard:
  track_rmse_px: 9.5
  identity_swaps: 52
  lift_mean_mm: 1.4
  interp_mean_mm: 2.15
  interp_max_mm: 20.5
  mesh_mean_mm: 0.77
