# `make regress`: upper limits per session and metric (lipanim.sessions.METRICS), each about
# 1.25x what the pipeline measured when the limit was set (2026-12-13, session 2: sessions
# regenerated with stickers centred on their markers and the jaw opening down and back;
# session 3: tracking limits tightened, hard's first frames tracked with the shape model;
# session 4: overlapping pairs refitted every frame, clean and hard tightened;
# session 5: live_mean_mm, the session streamed over TCP on this machine;
# session 6: clean made again at synth.crf 12, 770 kbit/s, from 23: its limits set afresh;
# session 10: clean's interp and mesh limits from the worst of four key phases: keys start at
# the rest frame, which moved from frame 1 to 0 when the tracker found all 16 in frame 0, and
# a one-frame shift of the key grid alone moves the interp error 0.466-0.577 mm mean and
# 3.5-5.7 mm max, the mesh 0.188-0.228 mm, with session 9's tracks as with these).
# Tighten as stages improve; a value above its limit is a regression (exit code 1).
clean:
  track_rmse_px: 0.16
  identity_swaps: 1
  lift_mean_mm: 0.31
  interp_mean_mm: 0.72
  interp_max_mm: 7.1
  mesh_mean_mm: 0.285
  live_mean_mm: 0.63
noisy:
  track_rmse_px: 0.45
  identity_swaps: 1
  lift_mean_mm: 0.38
  interp_mean_mm: 0.61
  interp_max_mm: 8.5  # session 4: 6.8 (tracks from frame 0: keys 2 frames earlier, a fast lip between two)
  mesh_mean_mm: 0.25
  live_mean_mm: 0.62
hard:
  track_rmse_px: 0.55
  identity_swaps: 1
  lift_mean_mm: 0.6
  interp_mean_mm: 1.42
  interp_max_mm: 16.4
  mesh_mean_mm: 0.55
  live_mean_mm: 1.35
